"""The training task: what the one trainer (``lumimvs.train.engine``) needs of a training problem.

A task holds its resolved configuration and says where samples come from (``sampler``), how the
final model is scored (``heldout``), what identifies its data (``fingerprint_key`` in
``doc_extras``: a resume on other data is refused) and what the model card adds (``card_extras``).
The loop, phases, checkpoints, exact resume, Ctrl-C, logs, DDP and the card's common part are the
trainer's. Tasks: ``lumimvs.train.tasks.lightstage`` (rendered lumitexels for a rig) and
``lumimvs.datasets.diligent_train`` (one DiLiGenT-MV object's cameras and lights).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from lumimvs.model.network import FeatureNet, NetworkConfig

Draw = Callable[[], tuple[np.ndarray, np.ndarray]]
"""One batch ``(x (k, 2, L) float32, view specification (k, 2, V) float32)`` of point pairs."""


class Task(abc.ABC):
    """A training problem. ``config`` must have ``to_dict()`` and the loop's fields: ``k``, ``lr``,
    ``lam``, ``reg_kind``, ``seed``, ``device``, ``threads``, ``log_every``, ``checkpoint_every``
    (optionally ``init`` and ``freeze_patterns`` for fine-tuning)."""

    config_format: ClassVar[str]
    """``format`` of the run's ``config.json`` (a resume reads only its own task's runs)."""
    stream: ClassVar[int]
    """Second word of the training seed sequence (``lumimvs.train.distributed.rank_entropy``)."""
    fingerprint_key: ClassVar[str]
    """The key of ``doc_extras`` that identifies the data; saved in every checkpoint, checked on resume."""
    runtime_fields: ClassVar[tuple[str, ...]] = ()
    """Configuration fields that may differ on resume (they do not change the result)."""
    later_fields: ClassVar[dict[str, Any]] = {}
    """Defaults of configuration fields that older runs' configs lack."""
    desc: str = "train"
    """The progress bar's label."""

    config: Any

    @abc.abstractmethod
    def network_config(self) -> NetworkConfig:
        """The network this task trains."""

    @abc.abstractmethod
    def phase_steps(self) -> dict[str, int]:
        """Steps of each of ``lumimvs.train.loop.PHASES``."""

    @abc.abstractmethod
    def doc_extras(self) -> dict[str, Any]:
        """Keys ``config.json`` holds beside the configuration, ``fingerprint_key`` among them."""

    @abc.abstractmethod
    def fingerprint_mismatch(self, path: Path, saved: dict[str, Any]) -> str:
        """The message refusing to resume the run whose ``config.json`` (``path``) is ``saved`` on this data."""

    @abc.abstractmethod
    def sampler(self, rng: np.random.Generator) -> Draw:
        """The training batches, drawn from ``rng`` only (its state is checkpointed)."""

    @abc.abstractmethod
    def heldout(self, net: FeatureNet, device: torch.device) -> dict[str, Any]:
        """The held-out loss of the model card (a fixed seeded set no training stream draws)."""

    def card_extras(self, doc: dict[str, Any]) -> dict[str, Any]:
        """Keys the model card holds beside the trainer's (configuration, steps, held-out loss)."""
        return {}
