"""Training of the photometric feature transform and the held-out evaluation of a model.

``run(TrainConfig(...), out_dir)`` pre-trains each branch alone, then trains the whole network,
with lumitexel pairs rendered on the fly; ``evaluate_model`` computes the paper's held-out
``L_main`` (Table 1). The ``lumimvs train`` / ``evaluate-model`` / ``patterns`` commands live in
``lumimvs.train.commands``.

The names below are imported lazily, so that ``lumimvs.train.commands`` (imported by the CLI at
start-up) does not pull in PyTorch and the renderer before a command needs them.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "EVAL_SEED": "evaluate", "evaluate_model": "evaluate",
    "CHECKPOINT_FILE": "trainer", "CONFIG_FILE": "trainer", "LOG_FILE": "trainer", "MODEL_DIR": "trainer",
    "PHASES": "trainer", "CheckpointError": "trainer", "ConfigMismatchError": "trainer", "TrainConfig": "trainer",
    "load_checkpoint": "trainer", "read_run_config": "trainer", "resolve_rig": "trainer", "run": "trainer",
    "split_steps": "trainer",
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
