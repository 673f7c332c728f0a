"""Training of the photometric feature transform and the held-out evaluation of a model.

``run(TrainConfig(...), out_dir)`` pre-trains each branch alone, then trains the whole network,
with lumitexel pairs rendered on the fly; ``evaluate_model`` computes the paper's held-out
``L_main`` (Table 1). One trainer (``engine``: the loop of ``loop``, the run folder of ``runs``,
``checkpoint``, DDP in ``distributed``) runs any ``task.Task``; ``tasks.lightstage`` is the rig's.
The ``lumimvs train`` / ``evaluate-model`` / ``patterns`` commands live in ``lumimvs.train.commands``;
``python -m lumimvs.train`` is ``lumimvs train --ddp``, for torchrun.

The names below are imported lazily, so that ``lumimvs.train.commands`` (imported by the CLI at
start-up) does not pull in PyTorch and the renderer before a command needs them.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "EVAL_SEED": "evaluate", "evaluate_model": "evaluate",
    "CHECKPOINT_FILE": "runs", "CONFIG_FILE": "runs", "LOG_FILE": "runs", "MODEL_DIR": "runs",
    "PHASES": "loop", "CheckpointError": "checkpoint", "ConfigMismatchError": "runs", "TrainConfig": "config",
    "load_checkpoint": "checkpoint", "read_run_config": "trainer", "resolve_rig": "tasks.lightstage", "run": "trainer",
    "split_steps": "config",
}

__all__ = [  # noqa: RUF022 - grouped like _EXPORTS
    "EVAL_SEED", "evaluate_model", "CHECKPOINT_FILE", "CONFIG_FILE", "LOG_FILE", "MODEL_DIR", "PHASES",
    "CheckpointError", "ConfigMismatchError", "TrainConfig", "load_checkpoint", "read_run_config", "resolve_rig",
    "run", "split_steps",
]
assert set(__all__) == set(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"lumimvs.train.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'lumimvs.train' has no attribute {name!r}")
