"""The one trainer: runs any ``lumimvs.train.task.Task`` into a run folder, resumably.

``train(task, out_dir)`` checks the run folder (``lumimvs.train.runs``), writes ``config.json``,
builds the network (seeded, restored from ``checkpoints/last.pt`` or started from an init model),
runs the phase loop (``lumimvs.train.loop``) and, once every step is done, scores the model on the
task's held-out set and saves it with its card. A run stopped at step ``s`` (``stop_at``, Ctrl-C,
a kill after a checkpoint) and resumed ends with bit-identical weights to an uninterrupted one:
the checkpoint holds the weights, Adam, every rank's generator states and the log window. That
needs the same device, torch thread count, PyTorch build and world size; ``device`` and
``threads`` may change on resume (the continuation is then only statistically equivalent), the
world size may not. CUDA kernels are not all deterministic.
"""

from __future__ import annotations

import datetime
from pathlib import Path
from typing import Any

import torch

from lumimvs.errors import LumimvsError
from lumimvs.io.files import write_json_atomic
from lumimvs.model.network import FeatureNet, save_model
from lumimvs.train.checkpoint import CheckpointError, load_checkpoint
from lumimvs.train.distributed import SINGLE, Dist, seeded_generators
from lumimvs.train.finetune import card_steps_with_init, init_record, load_init
from lumimvs.train.loop import PHASES, train_phases
from lumimvs.train.runs import (
    ConfigMismatchError,
    check_same_config,
    clear_run,
    read_config_doc,
    run_paths,
    trim_log,
)
from lumimvs.train.task import Task


def resolve_device(name: str) -> torch.device:
    """``auto`` (CUDA if available, else CPU), ``cpu`` or ``cuda[:N]``; ``LumimvsError`` for CUDA without CUDA."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise LumimvsError(f"device {name!r} requested but CUDA is not available (use --device cpu)")
    return torch.device(name)


def _check_world_size(path: Path, saved: int, dist: Dist) -> None:
    if saved != dist.world_size:
        how = "one process (plain lumimvs train)" if saved == 1 else f"{saved} processes (torchrun --nproc-per-node {saved})"
        raise ConfigMismatchError(f"{path}: the run was trained with {how}, this is {dist.world_size}; an exact "
                                  "resume needs the same world size (each rank continues its own sample stream)")


def _check_resume(task: Task, paths, doc: dict[str, Any], dist: Dist) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(saved config.json, checkpoint)`` of the run to resume, after every check that it is this run."""
    cfg_path, _, ckpt_path, _ = paths
    rules = {"ignore": task.runtime_fields, "defaults": task.later_fields}
    saved = read_config_doc(cfg_path, task.config_format)
    check_same_config(cfg_path, saved["config"], doc["config"], **rules)
    if saved.get(task.fingerprint_key) != doc[task.fingerprint_key]:
        raise ConfigMismatchError(task.fingerprint_mismatch(cfg_path, saved))
    _check_world_size(cfg_path, (saved.get("distributed") or {}).get("world_size", 1), dist)
    if not ckpt_path.exists():  # resuming from step 0 would silently rewrite the run's log
        raise CheckpointError(ckpt_path, None, "no such file: nothing to resume from (the run stopped before "
                              "its first checkpoint, or the file was removed); start over with --overwrite")
    ckpt = load_checkpoint(ckpt_path)
    check_same_config(ckpt_path, ckpt["config"], doc["config"], **rules)
    _check_world_size(ckpt_path, int(ckpt.get("world_size", 1)), dist)
    return saved, ckpt


def initial_state(task: Task, ckpt: dict[str, Any] | None, ckpt_path: Path, rank: int = 0):
    """``(net, numpy rng, torch noise generator, step, phase, optimizer state)`` of rank ``rank``:
    seeded from the task's seed and stream, or restored from the checkpoint ``ckpt``."""
    seed = int(task.config.seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = FeatureNet(task.network_config())
    rng, noise_gen = seeded_generators(seed, task.stream, rank)
    if ckpt is None:
        return net, rng, noise_gen, 0, None, None
    try:
        net.load_state_dict(ckpt["model"], strict=True)
        states = ckpt["rank_states"][rank] if "rank_states" in ckpt else ckpt
        rng.bit_generator.state = states["numpy_rng"]
        noise_gen.set_state(states["noise_rng"])
    except (RuntimeError, ValueError, TypeError, KeyError, IndexError) as e:
        raise CheckpointError(ckpt_path, None, f"does not fit this run ({type(e).__name__}: {e})") from None
    return net, rng, noise_gen, int(ckpt["step"]), ckpt["phase"], ckpt.get("optimizer")


def train(task: Task, out_dir: str | Path, resume: bool = False, overwrite: bool = False, progress: bool = True,
          stop_at: int | None = None, dist: Dist = SINGLE) -> Path:
    """Train ``task`` into the run folder ``out_dir``; returns ``out_dir``.

    ``resume`` continues the run there (the configuration must be the run's but for the task's
    ``runtime_fields``: ``ConfigMismatchError``; ``CheckpointError`` without a checkpoint);
    ``overwrite`` deletes a run there first; ``stop_at`` stops after that global step with a
    checkpoint and no model. Ctrl-C stops after the current step, checkpoints and raises
    ``KeyboardInterrupt``. Under DDP (``dist``) every rank calls this; rank 0 writes.
    """
    out_dir = Path(out_dir)
    cfg_path, log_path, ckpt_path, model_dir = paths = run_paths(out_dir, resume, overwrite)
    cfg = task.config
    device = dist.device(resolve_device(cfg.device))  # before anything is written
    doc = {"format": task.config_format, "version": 1, "config": cfg.to_dict(), **task.doc_extras(),
           "distributed": dist.record(cfg.k)}
    saved, ckpt = _check_resume(task, paths, doc, dist) if resume else ({}, None)
    init = getattr(cfg, "init", None)
    if init is not None:  # which weights the run started from, fixed when it first starts
        doc["init_model"] = saved.get("init_model") or init_record(init, task.network_config())
    dist.barrier()  # every rank has checked the folder before rank 0 changes it
    if dist.is_main:
        if overwrite:  # only once every check has passed
            clear_run(paths)
        out_dir.mkdir(parents=True, exist_ok=True)
        write_json_atomic(cfg_path, doc)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)

    net, rng, noise_gen, step, ckpt_phase, opt_state = initial_state(task, ckpt, ckpt_path, dist.rank)
    if ckpt is None and init is not None:
        load_init(net, init, doc["init_model"])
    if getattr(cfg, "freeze_patterns", False):  # no gradient at all: their backward is a (batch x LEDs) product
        for layer in (net.sensitive_patterns, net.insensitive_patterns):
            if layer is not None:
                layer.requires_grad_(False)
    net.to(device)
    net.set_generator(noise_gen)
    net.train()
    if dist.is_main:
        trim_log(log_path, step, resume)

    phase_steps = task.phase_steps()
    step = train_phases(net, cfg, phase_steps, task.sampler(rng), step=step, ckpt_phase=ckpt_phase,
                        opt_state=opt_state, rng=rng, noise_gen=noise_gen, ckpt_path=ckpt_path, log_path=log_path,
                        ckpt_extra={"config": doc["config"], task.fingerprint_key: doc[task.fingerprint_key]},
                        stop_at=stop_at, device=device, progress=progress, desc=task.desc,
                        log_window=(ckpt or {}).get("log_window"), dist=dist)
    if step == sum(phase_steps.values()) and dist.is_main:
        save_final(task, net, doc, step, model_dir, device)
    dist.barrier()  # the other ranks end with the model written
    return out_dir


def save_final(task: Task, net: FeatureNet, doc: dict[str, Any], step: int, model_dir: Path, device,
               snapshot_of: Path | None = None) -> Path:
    """Score ``net`` on the task's held-out set and save it with its card (``snapshot_of``: the run
    whose checkpoint it is, mid-training)."""
    net.eval()
    heldout = task.heldout(net, device)
    phase_steps, done, left = task.phase_steps(), {}, step
    for ph in PHASES:  # steps done per phase
        done[ph] = min(left, phase_steps[ph])
        left -= done[ph]
    card = {**task.card_extras(doc), "train_config": doc["config"], "steps": {**done, "total": step},
            "heldout_loss": heldout, "trained": datetime.date.today().isoformat()}
    if "init_model" in doc:
        card["init_model"] = doc["init_model"]
        card["steps"] = card_steps_with_init(card["steps"], doc["init_model"])
    if "distributed" in doc:
        card["distributed"] = doc["distributed"]
    if snapshot_of is not None:
        card["snapshot_of"] = {"run": str(snapshot_of), "planned_steps": {**phase_steps, "total": sum(phase_steps.values())}}
    net.to("cpu")
    return save_model(net, model_dir, card, overwrite=True)
