"""The phase loop every training task runs: fresh Adam per phase, log records, checkpoints, Ctrl-C.

Three phases counted by one global step (``PHASES``): the intensity-sensitive branch alone, the
intensity-insensitive branch alone, then the whole network with the combine-layer regulariser.
Each phase starts a fresh Adam, since the phases optimise different parameter sets and losses.
Ctrl-C (and, under torchrun, SIGTERM) is taken between steps; under DDP the ranks agree on the
step to stop at, and on the loss they log, through one small all-reduce per step.
"""

from __future__ import annotations

import datetime
import json
import math
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lumimvs.errors import LumimvsError
from lumimvs.model.loss import consistency_loss, e1_loss, total_loss
from lumimvs.model.network import FeatureNet
from lumimvs.train.checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, save_checkpoint
from lumimvs.train.distributed import SINGLE, Dist

PHASES = ("sensitive", "insensitive", "joint")


def phase_params(net: FeatureNet, phase: str, freeze_patterns: bool = False) -> list[torch.nn.Parameter]:
    """The parameters a phase optimises; with ``freeze_patterns`` never the pattern layers'."""
    if phase == "joint":
        params = list(net.parameters())
    else:
        mods = ((net.sensitive_patterns, net.sensitive_mlp) if phase == "sensitive"
                else (net.insensitive_patterns, net.insensitive_pre, net.insensitive_post))
        params = [p for m in mods if m is not None for p in m.parameters()]
    if freeze_patterns:
        frozen = {id(p) for p in pattern_parameters(net)}
        params = [p for p in params if id(p) not in frozen]
    return params


def make_optimizer(params: list[torch.nn.Parameter], lr: float, pattern_params: list[torch.nn.Parameter] = (),
                   pattern_lr: float | None = None) -> torch.optim.Adam:
    """Adam, fused where this PyTorch has it for the parameters' device (on the CPU about 3x faster
    than the per-tensor loop: docs/results.md, "Training"). With ``pattern_lr``, those of ``params``
    that are in ``pattern_params`` form a second group at that rate."""
    groups: list = params
    if pattern_lr is not None:
        ids = {id(p) for p in pattern_params}
        groups = [{"params": [p for p in params if id(p) not in ids]},
                  {"params": [p for p in params if id(p) in ids], "lr": pattern_lr}]
        groups = [g for g in groups if g["params"]]
    try:
        return torch.optim.Adam(groups, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(groups, lr=lr)


def pattern_parameters(net: FeatureNet) -> list[torch.nn.Parameter]:
    """The pattern layers' parameters (what a capture photographs)."""
    return [p for layer in (net.sensitive_patterns, net.insensitive_patterns) if layer is not None
            for p in layer.parameters()]


def phase_loss(net: FeatureNet, phase: str, x: torch.Tensor, v: torch.Tensor, cfg, model: torch.nn.Module | None = None):
    """(total loss, L_main) of one batch ``x (k, 2, L)``, ``v (k, 2, V)``; the forward pass runs
    through ``model`` (``net`` in its DDP wrapper) when given. Rows beyond ``cfg.k`` (the joint phase
    with ``consistency_weight``) are clusters of ``cfg.consistency_cluster_size`` neighbours, scored by
    ``consistency_loss`` only."""
    fwd = model if model is not None else net
    if phase == "joint":
        h = fwd(x, v)
        k = cfg.k
        main = e1_loss(h[:k, 0], h[:k, 1])
        loss = main if net.combine_weight is None or cfg.lam == 0 else \
            total_loss(h[:k, 0], h[:k, 1], net.combine_weight, cfg.lam, cfg.reg_kind)
        if len(h) > k:
            c = cfg.consistency_cluster_size
            hc = h[k:].reshape(-1, c, 2, h.shape[-1])
            loss = loss + cfg.consistency_weight * consistency_loss(hc[:, :, 0], hc[:, :, 1])
        return loss, main
    h = fwd(x, v, branch=phase)[:cfg.k]
    main = e1_loss(h[:, 0], h[:, 1])
    return main, main


class CleanStop(KeyboardInterrupt):
    """Ctrl-C taken at a step boundary: the state is consistent and is checkpointed."""


class DeferredInterrupt:
    """Turn SIGINT (and the given other signals) into a flag checked between steps, so Ctrl-C stops
    at a clean step boundary; a second one stops at once."""

    def __init__(self, signals: tuple[int, ...] = (signal.SIGINT,)):
        self.hit = False
        self._signals, self._old = signals, {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handler) for s in self._signals}
        return self

    def _handler(self, signum, frame):
        if self.hit:  # a second Ctrl-C: stop at once, without a checkpoint (the step may be half done)
            raise KeyboardInterrupt
        self.hit = True

    def __exit__(self, *exc):
        for s, old in self._old.items():
            signal.signal(s, old)
        return False


def _bounds(phase_steps: dict[str, int]) -> dict[str, tuple[int, int]]:
    out, s0 = {}, 0
    for ph in PHASES:
        out[ph] = (s0, s0 + phase_steps[ph])
        s0 += phase_steps[ph]
    return out


def train_phases(net: FeatureNet, cfg, phase_steps: dict[str, int], draw: Callable[[], tuple[np.ndarray, np.ndarray]], *,
                 step: int, ckpt_phase: str | None, opt_state, rng: np.random.Generator, noise_gen: torch.Generator,
                 ckpt_path: Path, log_path: Path, ckpt_extra: dict[str, Any], stop_at: int | None, device,
                 progress: bool, desc: str, log_window: list | None = None, dist: Dist = SINGLE) -> int:
    """Run the phases from ``step`` to the end or to ``stop_at``; returns the step reached.

    ``draw()`` gives one batch ``(x (k, 2, ...), view (k, 2, V))`` as numpy arrays from ``rng``. Each
    phase has a fresh Adam (``cfg.lr``; restored from ``opt_state`` when resuming inside ``ckpt_phase``).
    Every ``cfg.log_every`` steps rank 0 appends the window's mean loss over all ranks to ``log_path``;
    every ``cfg.checkpoint_every`` steps, at the end and on Ctrl-C (then ``KeyboardInterrupt``) it writes
    the state plus ``ckpt_extra``, with every rank's generator states.
    """
    total = sum(phase_steps.values())
    end_step = total if stop_at is None else min(total, max(int(stop_at), step))
    bounds = _bounds(phase_steps)
    current = {"phase": ckpt_phase or PHASES[0], "opt": None, "step": step}
    win_loss, win_main, win_n = log_window if log_window else (0.0, 0.0, 0)

    def checkpoint():
        states = dist.gather({"numpy_rng": rng.bit_generator.state, "noise_rng": noise_gen.get_state()})
        if not dist.is_main:
            return
        opt = current["opt"]
        extra = {"world_size": dist.world_size, "rank_states": states} if dist.active else {}
        save_checkpoint(ckpt_path, {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **ckpt_extra,
            "step": current["step"], "phase": current["phase"],
            "model": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
            "optimizer": None if opt is None else opt.state_dict(),
            "numpy_rng": rng.bit_generator.state, "noise_rng": noise_gen.get_state(), **extra,
            # the log record being summed, so that a resumed run writes the records of an uninterrupted one
            "log_window": [win_loss, win_main, win_n],
            "saved": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        })

    bar = None
    if progress and dist.is_main and step < end_step:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=step, unit="step", dynamic_ncols=True, desc=desc)
    # a resumed run has a checkpoint, a new one none: known alike on every rank, unlike the file system
    win_t0, start_step, had_ckpt = time.perf_counter(), step, ckpt_phase is not None
    signals = (signal.SIGINT, signal.SIGTERM) if dist.active else (signal.SIGINT,)
    log = open(log_path, "a") if dist.is_main else None
    try:
        with DeferredInterrupt(signals) as intr:
            for ph in PHASES:
                lo, hi = bounds[ph]
                if step >= hi or step >= end_step:
                    continue
                opt = make_optimizer(phase_params(net, ph, getattr(cfg, "freeze_patterns", False)), cfg.lr,
                                     pattern_parameters(net), getattr(cfg, "pattern_lr", None))
                if opt_state is not None and ckpt_phase == ph and step > lo:
                    opt.load_state_dict(opt_state)
                opt_state = None
                current.update(phase=ph, opt=opt)
                model = dist.wrap(net, ph)
                while step < min(hi, end_step):
                    x, v = draw()
                    loss, main = phase_loss(net, ph, torch.from_numpy(x).to(device), torch.from_numpy(v).to(device),
                                            cfg, model)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    step += 1
                    current["step"] = step
                    lv, mv, stop = loss.item(), main.item(), float(intr.hit)
                    if dist.active:  # the mean over the ranks' batches, and whether any rank was interrupted
                        lv, mv, stop = dist.sum([lv, mv, stop])
                        lv, mv = lv / dist.world_size, mv / dist.world_size
                    if not math.isfinite(lv):
                        raise LumimvsError(f"training diverged at step {step} (phase {ph}): loss is {lv}; "
                                           f"the last good state is {ckpt_path}")
                    win_loss, win_main, win_n = win_loss + lv, win_main + mv, win_n + 1
                    if step % cfg.log_every == 0 or step == hi or step == end_step:
                        dt = time.perf_counter() - win_t0
                        rec = {"step": step, "phase": ph, "loss": win_loss / win_n, "l_main": win_main / win_n,
                               "steps_per_s": win_n / dt if dt > 0 else None, "n": win_n,
                               "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
                        if log is not None:
                            log.write(json.dumps(rec) + "\n")
                            log.flush()
                        if bar is not None:
                            bar.set_postfix(phase=ph, loss=f"{rec['loss']:.2f}",
                                            steps_s=f"{rec['steps_per_s']:.1f}" if rec["steps_per_s"] else "-")
                        win_loss, win_main, win_n, win_t0 = 0.0, 0.0, 0, time.perf_counter()
                    if bar is not None:
                        bar.update(1)
                    if step % cfg.checkpoint_every == 0:
                        checkpoint()
                    if stop:
                        raise CleanStop
        # a resume of finished training (killed while writing the model) keeps the checkpoint it has
        if step > start_step or not had_ckpt:
            checkpoint()
    except CleanStop:
        checkpoint()
        raise
    finally:
        if log is not None:
            log.close()
        if bar is not None:
            bar.close()
    return step
