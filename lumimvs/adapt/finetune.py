"""The fine-tune loop: E1 on the capture's confident pairs plus generator pairs, pattern layers frozen.

Each step draws ``k`` confident points as clusters of near neighbours (so that the negatives include
points a few pixels away), each seen in two random consistent views, runs the network on their
measurements (one random colour channel per point, as training sees grey lumitexels) and adds the E1
loss of ``generator_k`` lumitexel pairs drawn as the base model's training drew them, and the
combine layer's regulariser. The held-out loss (E1 over fixed batches of held-out points) is
measured every ``eval_every`` steps; the best weights are kept and the loop stops after
``patience`` evaluations without a new best. A checkpoint after each evaluation (model, Adam,
random states, best weights) makes a killed fine-tune resume exactly.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from lumimvs.adapt.config import AdaptConfig
from lumimvs.errors import LumimvsError
from lumimvs.model.loss import e1_loss, regularizer
from lumimvs.model.model_files import training_config
from lumimvs.model.network import FeatureNet
from lumimvs.render.sampling import SamplingConfig, sample_training_batch
from lumimvs.train.tasks.lightstage import SAMPLING_FIELDS
from lumimvs.train.trainer import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, load_checkpoint, save_checkpoint

#: ``TrainConfig`` fields that are ``SamplingConfig`` fields of the same name and meaning.


@dataclass
class PairSet:
    """Confident points of one capture: measurements per consistent view, and near neighbours."""

    meas: np.ndarray
    """``(P, V, C, m)`` float32 measurements (0 where the view does not see the point)."""
    ok: np.ndarray
    """``(P, V)`` bool consistent views."""
    view_spec: np.ndarray
    """``(V, 2)`` float32 ``[cos theta, sin theta]`` of the views."""
    neighbours: list = field(default_factory=list)
    """Per point the indices of the other points within the neighbour radius."""

    @classmethod
    def build(cls, meas, ok, theta, xyz, radius) -> PairSet:
        """``radius``: ``(P,)`` mm per point (neighbour radius)."""
        tree = cKDTree(xyz)
        nb = [np.array([j for j in tree.query_ball_point(xyz[i], float(radius[i])) if j != i], np.int64)
              for i in range(len(xyz))]
        spec = np.stack([np.cos(theta), np.sin(theta)], -1).astype(np.float32)
        return cls(np.ascontiguousarray(meas), ok, spec, nb)

    def __len__(self) -> int:
        return len(self.ok)

    def draw(self, rng: np.random.Generator, k: int, cluster: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``k`` distinct points in clusters of ``cluster`` near neighbours, each with two distinct
        consistent views and one colour channel: ``(points (k,), views (k, 2), channels (k,))``.
        One channel per point, as the network is trained (a grey lumitexel per sample), and a third
        of the cost of all three."""
        P = len(self)
        k = min(k, P)
        chosen: list[int] = []
        used = np.zeros(P, bool)
        while len(chosen) < k:
            a = int(rng.integers(P))
            if used[a]:
                continue
            group = [a]
            free = self.neighbours[a][~used[self.neighbours[a]]]
            if len(free) and cluster > 1:
                group += [int(j) for j in rng.permutation(free)[:cluster - 1]]
            for j in group[:k - len(chosen)]:
                used[j] = True
                chosen.append(j)
        pts = np.array(chosen, np.int64)
        views = np.empty((k, 2), np.int64)
        for i, p in enumerate(pts):
            views[i] = rng.choice(np.flatnonzero(self.ok[p]), 2, replace=False)
        return pts, views, rng.integers(self.meas.shape[2], size=k)


def capture_features(net: FeatureNet, pairs: PairSet, pts: np.ndarray, views: np.ndarray, chans: np.ndarray,
                     device) -> torch.Tensor:
    """``(k, 2, d)``: the network's features of the points' measurements in their two views (one channel each)."""
    x = pairs.meas[pts[:, None], views, chans[:, None]]    # (k, 2, m)
    xt = torch.from_numpy(np.ascontiguousarray(x)).to(device)
    st = torch.from_numpy(np.ascontiguousarray(pairs.view_spec[views])).to(device)
    return net.features_from_measurements(*net.split_measurements(xt), st)


def sampling_of(card: dict) -> SamplingConfig:
    """The generator distribution the base model was trained on (``training_config`` of its card)."""
    tc = training_config(card)
    return SamplingConfig(**{f: tc[f] for f in SAMPLING_FIELDS if f in tc})


def heldout_batches(pairs: PairSet, cfg: AdaptConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """The fixed held-out batches (the same for every evaluation of a round)."""
    rng = np.random.default_rng([cfg.seed, 0x4E1D, 1])
    return [pairs.draw(rng, cfg.k, cfg.cluster_size) for _ in range(cfg.heldout_batches)]


def heldout_loss(net: FeatureNet, pairs: PairSet, batches, device) -> float:
    """Mean E1 over the held-out batches (evaluation mode, no noise)."""
    was = net.training
    net.eval()
    with torch.no_grad():
        vals = [float(e1_loss(*capture_features(net, pairs, *b, device).unbind(1))) for b in batches]
    net.train(was)
    return float(np.mean(vals))


@dataclass
class FinetuneResult:
    """What a round's fine-tune did."""

    net: FeatureNet
    """The network with the best held-out weights (on the CPU)."""
    heldout_before: float
    heldout_best: float
    best_step: int
    steps: int
    history: list
    """``[step, held-out loss]`` at every evaluation."""


def finetune(net: FeatureNet, train: PairSet, held: PairSet, rig, cfg: AdaptConfig, checkpoint: Path,
             identity: dict, device: torch.device, progress: bool = False) -> FinetuneResult:
    """Fine-tune ``net`` (changed in place; pattern layers frozen) as the module docstring says.

    ``checkpoint``: the resume file; ``identity``: what it must have been made from (the round's
    inputs and settings), else it is refused."""
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        return _finetune(net, train, held, rig, cfg, checkpoint, identity, device, progress)
    finally:
        torch.set_num_threads(threads)


def _finetune(net, train, held, rig, cfg, checkpoint, identity, device, progress) -> FinetuneResult:
    net.to(device).train()
    frozen = [p for layer in (net.sensitive_patterns, net.insensitive_patterns) if layer is not None
              for p in layer.parameters()]
    for p in frozen:
        p.requires_grad_(False)
    params = [p for p in net.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    rng = np.random.default_rng([cfg.seed, 0xADA7])
    gen_rng = np.random.default_rng([cfg.seed, 0x6E4])
    noise = torch.Generator(device="cpu")
    noise.manual_seed(int(np.random.SeedSequence([cfg.seed, 0x1015E]).generate_state(1)[0]))
    net.set_generator(noise)
    sampling = sampling_of(getattr(net, "card", {}) or {})
    batches = heldout_batches(held, cfg)
    buf = np.empty((2 * cfg.generator_k, 1, rig.n_leds), np.float32) if cfg.generator_k else None

    step, best_step, bad = 0, 0, 0
    before = heldout_loss(net, held, batches, device) if not checkpoint.exists() else None
    best_loss, best_state, history = before, None, [[0, before]]
    if checkpoint.exists():
        ck = load_checkpoint(checkpoint)
        if ck.get("phase") != "adapt" or ck.get("config") != identity:
            raise LumimvsError(f"{checkpoint}: a fine-tune of other inputs or settings; pass --overwrite to redo it")
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        rng.bit_generator.state = ck["numpy_rng"]["batch"]
        gen_rng.bit_generator.state = ck["numpy_rng"]["generator"]
        noise.set_state(ck["noise_rng"])
        step, best_step, bad = int(ck["step"]), int(ck["best_step"]), int(ck["bad"])
        before, best_loss, history = float(ck["before"]), float(ck["best_loss"]), [list(h) for h in ck["history"]]
        best_state = ck["best_model"]
    if best_state is None:
        best_state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}

    def save():
        save_checkpoint(checkpoint, {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "config": identity, "phase": "adapt",
            "step": step, "model": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
            "optimizer": opt.state_dict(), "numpy_rng": {"batch": rng.bit_generator.state,
                                                          "generator": gen_rng.bit_generator.state},
            "noise_rng": noise.get_state(), "best_model": best_state, "best_step": best_step, "bad": bad,
            "before": before, "best_loss": best_loss, "history": history})

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=step, desc="adapt", unit="step")
    while step < cfg.steps and bad < cfg.patience:
        h = capture_features(net, train, *train.draw(rng, cfg.k, cfg.cluster_size), device)
        loss = e1_loss(h[:, 0], h[:, 1])
        if cfg.generator_k:
            b = sample_training_batch(rig, cfg.generator_k, gen_rng, sampling, out=buf)
            g = net(torch.from_numpy(b.lumitexels).to(device), torch.from_numpy(b.view_spec).to(device))
            loss = loss + cfg.generator_weight * e1_loss(g[:, 0], g[:, 1])
        if net.combine_weight is not None and cfg.lam:
            loss = loss + cfg.lam * regularizer(net.combine_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        if not math.isfinite(loss.item()):
            raise LumimvsError(f"the adaptation diverged at step {step} (loss {loss.item()}); try a smaller lr")
        if bar is not None:
            bar.update(1)
        if step % cfg.eval_every == 0 or step == cfg.steps:
            val = heldout_loss(net, held, batches, device)
            history.append([step, val])
            if val < best_loss:
                best_loss, best_step, bad = val, step, 0
                best_state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
            else:
                bad += 1
            save()
            if bar is not None:
                bar.set_postfix(heldout=f"{val:.2f}", best=f"{best_loss:.2f}")
    if bar is not None:
        bar.close()
    if not checkpoint.exists():
        save()
    out = copy.deepcopy(net).cpu()
    out.load_state_dict(best_state)
    out.set_generator(None)
    out.eval()
    for p in out.parameters():
        p.requires_grad_(True)
    return FinetuneResult(out, float(before), float(best_loss), best_step, step, history)
