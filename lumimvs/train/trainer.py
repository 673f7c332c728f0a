"""Training of ``FeatureNet`` for a rig: the lightstage task run by the one trainer.

``run(TrainConfig(...), out_dir)`` is ``lumimvs.train.engine.train`` of a
``lumimvs.train.tasks.lightstage.LightstageTask``: three phases (each branch alone, then the
whole network; ``lumimvs.train.loop``), exact resume, Ctrl-C, the run folder of
``lumimvs.train.runs``, optionally data-parallel under torchrun (``lumimvs.train.distributed``).
``export_snapshot`` saves the model of a run's latest checkpoint. The names other modules have
always imported from here stay importable from here.
"""

from __future__ import annotations

from pathlib import Path

import torch

from lumimvs.errors import FormatError
from lumimvs.io.files import OutputExistsError
from lumimvs.model.network import FeatureNet
from lumimvs.train.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from lumimvs.train.config import PHASE_SHARES, RUNTIME_FIELDS, TrainConfig, split_steps
from lumimvs.train.distributed import SINGLE, Dist
from lumimvs.train.engine import resolve_device, save_final, train
from lumimvs.train.loop import PHASES
from lumimvs.train.runs import CHECKPOINT_FILE, CONFIG_FILE, LOG_FILE, MODEL_DIR, ConfigMismatchError, read_config_doc
from lumimvs.train.tasks.lightstage import CONFIG_FORMAT, LightstageTask, resolve_rig

__all__ = [  # noqa: RUF022 - what the package has always offered here, grouped by origin
    "CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "CheckpointError", "load_checkpoint", "save_checkpoint",
    "PHASE_SHARES", "RUNTIME_FIELDS", "TrainConfig", "split_steps", "resolve_device", "PHASES",
    "CHECKPOINT_FILE", "CONFIG_FILE", "LOG_FILE", "MODEL_DIR", "ConfigMismatchError", "CONFIG_FORMAT",
    "resolve_rig", "run", "read_run_config", "export_snapshot", "FeatureNet",
]


def run(config: TrainConfig, out_dir: str | Path, resume: bool = False, overwrite: bool = False,
        progress: bool = True, stop_at: int | None = None, dist: Dist = SINGLE) -> Path:
    """Train a model as ``config`` says into the run folder ``out_dir``; returns ``out_dir``.

    ``resume`` continues the run from ``checkpoints/last.pt`` (the configuration must be the
    run's except for ``RUNTIME_FIELDS``); ``overwrite`` deletes a run there first; ``stop_at`` stops
    after that global step (a checkpoint, no model): training in time slices. The final model goes
    to ``out_dir/model`` with a card holding the rig, the configuration, the steps per phase, the
    held-out L_main and the world size. Raises ``OutputExistsError`` (a run there, neither flag),
    ``ConfigMismatchError``, ``CheckpointError``, ``FormatError``, ``RigError``.
    """
    return train(LightstageTask(config), out_dir, resume=resume, overwrite=overwrite, progress=progress,
                 stop_at=stop_at, dist=dist)


def read_run_config(run_dir: str | Path) -> TrainConfig:
    """The ``TrainConfig`` saved in a run folder's ``config.json``."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise FormatError(path, None, "no such file (not a training run folder?)")
    return TrainConfig.from_dict(read_config_doc(path, CONFIG_FORMAT)["config"], str(path))


def export_snapshot(run_dir: str | Path, out_dir: str | Path, overwrite: bool = False) -> Path:
    """Save the model of a run's latest checkpoint (mid-training) as a model folder with a card
    (steps done so far, held-out L_main, ``snapshot_of`` naming the run). The run itself is untouched
    and can be resumed."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    if (out_dir / "model.json").exists() and not overwrite:
        raise OutputExistsError(f"{out_dir}: holds a model; pass --overwrite to replace it")
    task = LightstageTask(read_run_config(run_dir))
    doc = read_config_doc(run_dir / CONFIG_FILE, CONFIG_FORMAT)
    ckpt = load_checkpoint(run_dir / CHECKPOINT_FILE)
    net = FeatureNet(task.network_config())
    try:
        net.load_state_dict(ckpt["model"], strict=True)
    except (RuntimeError, KeyError) as e:
        raise CheckpointError(run_dir / CHECKPOINT_FILE, None, f"does not fit this run ({e})") from None
    save_final(task, net, doc, int(ckpt["step"]), out_dir, torch.device("cpu"), snapshot_of=run_dir)
    return out_dir
