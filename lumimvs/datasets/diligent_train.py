"""The DiLiGenT-MV training task: the raw-input network for one object, on samples lit by the
object's own calibrated lights and seen from its own cameras (``lumimvs.datasets.diligent_samples``).

DiLiGenT-MV has no programmable lighting, so the network takes the raw measurement vector (all 96
lights or a fixed subset, ``light_subset``) in both branches, without pattern layers
(``NetworkConfig.raw_inputs``); its multiplicative training noise is 5 % by default (real photos
are noisier than the lightstage's 1 %). The loop, run folder, checkpoints, exact resume, Ctrl-C
and DDP are the one trainer's (``lumimvs.train.engine``). This task reads a dataset, so it sits in
the datasets layer, above the trainer it uses.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click
import numpy as np

from lumimvs.cli_config import check_bounds, same_bounds
from lumimvs.cli_types import bounded
from lumimvs.datasets.diligent_mv import open_object
from lumimvs.datasets.diligent_samples import DiligentSetup, heldout_loss, input_median, sample_diligent_batch
from lumimvs.errors import FormatError
from lumimvs.model.network import FeatureNet, NetworkConfig
from lumimvs.train.config import TrainConfig
from lumimvs.train.distributed import SINGLE, Dist
from lumimvs.train.engine import train
from lumimvs.train.task import Draw, Task

CONFIG_FORMAT = "lumimvs.diligent-train-config"
TRAIN_STREAM = 0xD1A1
#: Fields that may differ on resume; the root may move (another mount point): the data itself is
#: checked by its fingerprint.
RUNTIME_FIELDS = ("device", "threads", "checkpoint_every", "log_every", "root")


@dataclass
class DiligentTrainConfig:
    """Everything that determines a DiLiGenT-MV training run (saved as ``RUN/config.json``). The
    trainer's settings take the values, within the bounds, of ``TrainConfig``'s."""

    root: str = ""
    """The DiLiGenT-MV root (holding ``mvpmsData/``)."""
    object: str = "bear"
    lights: int = bounded(96, click.IntRange(1, 96))
    """Number of lights used (a fixed subset, ``light_subset``)."""
    steps_sensitive: int = same_bounds(TrainConfig, "steps_sensitive", 20_000)
    steps_insensitive: int = same_bounds(TrainConfig, "steps_insensitive", 20_000)
    steps_joint: int = same_bounds(TrainConfig, "steps_joint", 60_000)
    k: int = same_bounds(TrainConfig, "k", 25)
    lr: float = same_bounds(TrainConfig, "lr", 1e-4)
    lam: float = same_bounds(TrainConfig, "lam", 3.0)
    reg_kind: str = same_bounds(TrainConfig, "reg_kind", "fro")
    noise_sigma: float = same_bounds(TrainConfig, "noise_sigma", 0.05)
    seed: int = same_bounds(TrainConfig, "seed", 0)
    network: dict | None = None
    """Overrides of ``NetworkConfig`` fields (``raw_inputs`` and ``noise_sigma`` are set here)."""
    checkpoint_every: int = same_bounds(TrainConfig, "checkpoint_every", 1000)
    log_every: int = same_bounds(TrainConfig, "log_every", 100)
    eval_batches: int = same_bounds(TrainConfig, "eval_batches", 50)
    device: str = "auto"
    threads: int | None = same_bounds(TrainConfig, "threads", None)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "<diligent train config>") -> DiligentTrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        if not isinstance(d, dict):
            raise FormatError(source, None, "expected an object")
        unknown = sorted(set(d) - known)
        if unknown:
            raise FormatError(source, unknown[0], f"unknown field (known: {sorted(known)})")
        return cls(**d)

    def network_config(self) -> NetworkConfig:
        net = dict(self.network or {})
        net.update(raw_inputs=int(self.lights), noise_sigma=float(self.noise_sigma), n_leds=None)
        try:
            return NetworkConfig.from_dict(net)
        except (FormatError, TypeError) as e:
            raise FormatError("<diligent train config>", "network", str(e)) from None

    def phase_steps(self) -> dict[str, int]:
        s = {"sensitive": self.steps_sensitive, "insensitive": self.steps_insensitive, "joint": self.steps_joint}
        if self.network_config().branch != "both":
            s["sensitive"] = s["insensitive"] = 0
        return s


class DiligentTask(Task):
    """Train the raw-input network for ``config.object`` of the DiLiGenT-MV root ``config.root``."""

    config_format = CONFIG_FORMAT
    stream = TRAIN_STREAM
    fingerprint_key = "dataset_fingerprint"
    runtime_fields = RUNTIME_FIELDS

    def __init__(self, config: DiligentTrainConfig):
        check_bounds(config, "<diligent train config>")
        self.config, self.netcfg = config, config.network_config()
        self.obj = open_object(config.root, config.object)
        self.setup = DiligentSetup.from_object(self.obj, config.lights)
        self.desc = f"train {config.object}"

    def network_config(self) -> NetworkConfig:
        return self.netcfg

    def phase_steps(self) -> dict[str, int]:
        return self.config.phase_steps()

    def doc_extras(self) -> dict[str, Any]:
        return {"dataset_fingerprint": self.setup.fingerprint(), "lights": self.setup.lights.tolist(),
                "view_angles": self.obj.view_angles()[0].tolist()}

    def fingerprint_mismatch(self, path: Path, saved: dict[str, Any]) -> str:
        return (f"{path}: the run was trained on other data (dataset fingerprint "
                f"{saved.get('dataset_fingerprint')}, now {self.setup.fingerprint()})")

    def sampler(self, rng: np.random.Generator) -> Draw:
        def draw():
            b = sample_diligent_batch(self.setup, self.config.k, rng)
            return b.x, b.view_spec

        return draw

    def heldout(self, net: FeatureNet, device) -> dict[str, Any]:
        return heldout_loss(net, self.setup, self.config.eval_batches, self.config.k, device)

    def card_extras(self, doc: dict[str, Any]) -> dict[str, Any]:
        return {"dataset": "DiLiGenT-MV", "diligent": {
            "object": self.config.object, "lights": doc["lights"], "dataset_fingerprint": doc["dataset_fingerprint"],
            "view_angles": doc["view_angles"], "input_median": input_median(self.setup)}}


def run(cfg: DiligentTrainConfig, out_dir: str | Path, resume: bool = False, overwrite: bool = False,
        progress: bool = True, stop_at: int | None = None, dist: Dist = SINGLE) -> Path:
    """Train the raw-input model for one DiLiGenT-MV object into the run folder ``out_dir``; the
    contract of ``lumimvs.train.trainer.run`` (``resume``, ``overwrite``, ``stop_at``, Ctrl-C, DDP)."""
    return train(DiligentTask(cfg), out_dir, resume=resume, overwrite=overwrite, progress=progress,
                 stop_at=stop_at, dist=dist)
