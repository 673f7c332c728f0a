"""``TrainConfig``: everything that determines a lightstage training run, and its step budget.

Saved as ``RUN/config.json``; ``LATER_FIELDS`` gives the defaults of fields added after runs were
first saved, so an older run still resumes (``lumimvs.train.runs.check_same_config``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import click

from lumimvs.cli_config import check_bounds
from lumimvs.cli_types import NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, POSITIVE_INT, SHARE, bounded, finite
from lumimvs.errors import FormatError
from lumimvs.model.network import NetworkConfig
from lumimvs.model.sensor_noise import SensorNoiseConfig
from lumimvs.train.evaluate import DEFAULT_BATCHES

#: Fields that may differ when resuming: they do not change the result.
RUNTIME_FIELDS = ("device", "threads", "checkpoint_every", "log_every")
#: Share of a total step budget (``--steps N``) given to each phase of a two-branch model: the paper's 100K:100K:300K.
PHASE_SHARES = {"sensitive": 0.2, "insensitive": 0.2, "joint": 0.6}
#: Fields added after runs were first saved: an older run's config without them had their default.
LATER_FIELDS = {"occlusion": 0.0, "init": None, "metal_share": 0.0, "max_pair_angle": None, "cluster_size": 1,
                "cluster_radius": 3.0, "sensor_noise": None, "led_gain_sigma": 0.0, "view_gain_sigma": 0.0,
                "interreflection": 0.0, "interreflection_strength": 0.3, "freeze_patterns": False,
                "conductor_share": 0.0, "conductor_fresnel": "exact", "exact_dielectric_share": 0.0,
                "coat_share": 0.0, "correlated_masking_share": 0.0,
                "coat_brushed_metals": True, "led_position_sigma": 0.0,
                "led_size": 0.0, "led_size_samples": 4, "pattern_lr": None, "consistency_weight": 0.0,
                "consistency_clusters": 4, "consistency_cluster_size": 5, "consistency_radius": 2.0,
                "consistency_max_pair_angle": 50.0}
#: Readings of the regulariser (``lumimvs.model.loss.regularizer``).
REG_KINDS = ("fro", "l1", "rows")


@dataclass
class TrainConfig:
    """Everything that determines a training run (saved as ``RUN/config.json``)."""

    rig: str = "lightstage-paper"
    """Rig: a preset name (``lightstage-paper``, ``lightstage-lite``) or the path of a ``rig.json``."""

    steps_sensitive: int = bounded(100_000, NON_NEGATIVE_INT)
    """Steps of phase 1, the intensity-sensitive branch alone (the paper: 100K). Forced to 0 when that
    branch is absent or the model has a single branch."""

    steps_insensitive: int = bounded(100_000, NON_NEGATIVE_INT)
    """Steps of phase 2, the intensity-insensitive branch alone (the paper: 100K). Forced to 0 like
    ``steps_sensitive``."""

    steps_joint: int = bounded(300_000, NON_NEGATIVE_INT)
    """Steps of phase 3, the whole network with the combine layer and regulariser (the paper: 300K)."""

    k: int = bounded(25, click.IntRange(min=2))
    """Point pairs per batch (the paper: 25; L_main of uninformative features is about k ln k)."""

    lr: float = bounded(1e-4, POSITIVE)
    """Adam learning rate (the paper: 1e-4); each phase starts a fresh Adam."""

    pattern_lr: float | None = bounded(None, POSITIVE)
    """Adam learning rate of the pattern layers (``None``: ``lr``, the paper's one rate). A fine-tune
    from a trained model moves its patterns little at the networks' rate; a higher rate here lets
    them follow a new generator without unsettling the networks after them (``docs/results.md``,
    "Averaging fine-tunes, and a fine-tune that moves the patterns")."""

    consistency_weight: float = bounded(0.0, NON_NEGATIVE)
    """Weight of the local-consistency term (``lumimvs.model.loss.consistency_loss``) beside ``L_main``
    in the joint phase: each step also draws ``consistency_clusters`` clusters of neighbouring points
    and asks their features to differ from each other alike in both views, which is what the stereo's
    NCC compares over a window (0 = off, the paper's loss; docs/results.md, "A local-consistency term
    in training")."""

    consistency_clusters: int = bounded(4, POSITIVE_INT)
    """Clusters per step of the consistency term."""

    consistency_cluster_size: int = bounded(5, click.IntRange(min=2))
    """Points per cluster of the consistency term."""

    consistency_radius: float = bounded(2.0, POSITIVE)
    """Largest distance (mm) of a consistency cluster's points from its anchor: about the stereo's
    window on the surface (11 pixels of 0.35 mm at 512 x 375)."""

    consistency_max_pair_angle: float = bounded(50.0, finite(0, 180, min_open=True))
    """Largest turntable angle (degrees) between a consistency cluster's two views: the stereo's sources."""

    lam: float = bounded(3.0, NON_NEGATIVE)
    """Weight of the regulariser ``||W_combine||`` in the joint phase (the paper: 3)."""

    reg_kind: str = bounded("fro", click.Choice(REG_KINDS))
    """Reading of the regulariser (``lumimvs.model.loss.regularizer``): ``fro``, ``l1`` or ``rows``."""

    noise_sigma: float = bounded(0.01, finite(0, 1, max_open=True))
    """Std of the multiplicative ``N(1, sigma)`` measurement noise in training (the paper: 1 %).
    Copied into the network configuration's ``noise_sigma``."""

    sensor_noise: SensorNoiseConfig | dict | None = None
    """Physical photo noise instead of the multiplicative ``noise_sigma`` (``None``: the paper's 1 %):
    a ``lumimvs.model.sensor_noise.SensorNoiseConfig`` or a dict of its fields; the measurements are
    rebuilt from noisy positive and negative photos. Copied into the network configuration."""

    occlusion: float = bounded(0.0, SHARE)
    """Share of the training points self-shadowed by a random occluder fixed in the object frame
    (``lumimvs.render.sampling.SamplingConfig.occlusion``; 0 = the paper's unoccluded generator)."""

    metal_share: float = bounded(0.0, SHARE)
    """Share of the training points whose material is redrawn from a brushed-metal prior (dark,
    shiny, strongly anisotropic; ``lumimvs.render.sampling.SamplingConfig.metal_share``; 0 = the
    paper's generator)."""

    max_pair_angle: float | None = bounded(None, finite(0, 180, min_open=True))
    """Largest turntable angle (degrees) between the two views of a training pair
    (``lumimvs.render.sampling.SamplingConfig.max_pair_angle``; ``None`` = any, the paper's generator)."""

    cluster_size: int = bounded(1, POSITIVE_INT)
    """Training points per cluster of neighbours a few mm apart, same material, same views
    (``lumimvs.render.sampling.SamplingConfig.cluster_size``; 1 = independent points, the paper's generator)."""

    cluster_radius: float = bounded(3.0, POSITIVE)
    """Largest distance (mm) of a cluster's neighbours from its anchor."""

    led_gain_sigma: float = bounded(0.0, NON_NEGATIVE)
    """LED calibration error: per-LED factors ``N(1, sigma)`` shared by a batch
    (``lumimvs.render.sampling.SamplingConfig.led_gain_sigma``; 0 = the paper's generator)."""

    led_position_sigma: float = bounded(0.0, NON_NEGATIVE)
    """Calibration error of the LED positions, mm per axis (``SamplingConfig.led_position_sigma``; 0 =
    the paper's generator)."""

    led_size: float = bounded(0.0, NON_NEGATIVE)
    """Side of each LED's square emitter, mm (``SamplingConfig.led_size``; 0 = point LEDs, the paper's)."""

    led_size_samples: int = bounded(4, POSITIVE_INT)
    """Point LEDs spread over each square emitter, a square number (``SamplingConfig.led_size_samples``)."""

    view_gain_sigma: float = bounded(0.0, NON_NEGATIVE)
    """Camera gain error per view (``SamplingConfig.view_gain_sigma``; 0 = the paper's generator)."""

    interreflection: float = bounded(0.0, SHARE)
    """Share of the points given a smooth interreflection term (``SamplingConfig.interreflection``; 0 = none)."""

    interreflection_strength: float = bounded(0.3, NON_NEGATIVE)
    """Largest strength of that term, relative to the lumitexel's mean (``SamplingConfig.interreflection_strength``)."""

    conductor_share: float = bounded(0.0, SHARE)
    """Share of the training points redrawn as conductors: real metals' complex indices of refraction,
    little diffuse, a metal's specular scale (``SamplingConfig.conductor_share``; 0 = the paper's
    generator, Schlick's Fresnel at F0 = 0.04 only)."""

    conductor_fresnel: Literal["exact", "schlick"] = "exact"
    """Fresnel of those conductors: ``exact`` (of the complex index) or ``schlick`` (Schlick's with the
    metal's normal-incidence reflectance as F0; ``SamplingConfig.conductor_fresnel``)."""

    exact_dielectric_share: float = bounded(0.0, SHARE)
    """Share of the other training points given a dielectric's exact Fresnel of an IOR in [1.3, 1.8]
    instead of Schlick's at F0 = 0.04 (``SamplingConfig.exact_dielectric_share``; 0 = the paper's)."""

    coat_share: float = bounded(0.0, SHARE)
    """Share of the points that are not conductors drawn as plastics: a rough dielectric coat of an
    IOR in [1.3, 1.8] over their diffuse base (``SamplingConfig.coat_share``; 0 = the paper's)."""

    coat_brushed_metals: bool = False
    """Whether coats fall on the brushed metals (``metal_share``) too (``SamplingConfig.coat_brushed_metals``;
    runs saved before the field existed did)."""

    correlated_masking_share: float = bounded(0.0, SHARE)
    """Share of the points with height-correlated Smith masking instead of the separable one
    (``SamplingConfig.correlated_masking_share``; 0 = the paper's)."""

    init: str | None = None
    """A model folder (or ``default``) whose weights start the run instead of a random
    initialisation: fine-tuning. Its network configuration must equal this run's."""

    freeze_patterns: bool = False
    """Keep the pattern layers (the lighting patterns a capture photographs) fixed and train only the
    networks after them, so that captures already photographed with the initial model's patterns
    (``init``) stay valid for the fine-tuned model."""

    seed: int = bounded(0, NON_NEGATIVE_INT)
    """Seed of the network initialisation, the training samples and the noise."""

    network: NetworkConfig | dict | None = None
    """Network shape: a ``NetworkConfig``, or a dict of its fields overriding the defaults, or ``None``
    (defaults: 3 sensitive + 5 insensitive measurements, 8 + 8 code entries). ``n_leds`` is taken from
    the rig; a pattern-mode network is required."""

    checkpoint_every: int = bounded(1000, POSITIVE_INT)
    """Write ``checkpoints/last.pt`` every this many steps (and always at the end and on Ctrl-C)."""

    log_every: int = bounded(100, POSITIVE_INT)
    """Append a record to ``log.jsonl`` every this many steps (mean loss of the steps since the last record)."""

    eval_batches: int = bounded(DEFAULT_BATCHES, click.IntRange(min=2))
    """Batches of the held-out evaluation of the final model (its card's ``heldout_loss``)."""

    device: str = "auto"
    """``auto`` (CUDA if available, else CPU), ``cpu`` or ``cuda`` (or ``cuda:N``). Rendering is on the CPU.
    May differ on resume (see the module docstring for what that does to exactness)."""

    threads: int | None = bounded(None, POSITIVE_INT)
    """``torch.set_num_threads`` for the run; ``None`` keeps PyTorch's default. Keep it for an exact resume."""

    def __post_init__(self):
        if isinstance(self.network, dict):
            self.network = dict(self.network)
        if self.sensor_noise is not None and not isinstance(self.sensor_noise, SensorNoiseConfig):
            try:
                self.sensor_noise = SensorNoiseConfig.from_dict(self.sensor_noise)
            except FormatError as e:
                raise FormatError("<train config>", f"sensor_noise.{e.field}" if e.field else "sensor_noise",
                                  e.problem) from None

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        if isinstance(self.network, NetworkConfig):
            d["network"] = self.network.to_dict()
        if isinstance(self.sensor_noise, SensorNoiseConfig):
            d["sensor_noise"] = self.sensor_noise.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "<train config>") -> TrainConfig:
        if not isinstance(d, dict):
            raise FormatError(source, None, "expected an object")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise FormatError(source, unknown[0], f"unknown field (known: {sorted(known)})")
        cfg = cls(**d)
        if isinstance(cfg.network, dict) and "n_leds" in cfg.network:
            try:
                cfg.network = NetworkConfig.from_dict(cfg.network)
            except FormatError as e:
                raise FormatError(source, f"network.{e.field}" if e.field else "network", e.problem) from None
        return cfg

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Raise ``FormatError`` naming the offending field (``check_bounds``: each field's own bounds,
        those of its option)."""
        def bad(fld, problem):
            raise FormatError("<train config>", fld, problem)

        if not isinstance(self.rig, (str, Path)) or not str(self.rig):
            bad("rig", f"must be a preset name or a rig.json path, got {self.rig!r}")
        check_bounds(self, "<train config>")
        if self.cluster_size > self.k:
            bad("cluster_size", f"must be an integer in [1, k = {self.k}], got {self.cluster_size!r}")
        if round(self.led_size_samples ** 0.5) ** 2 != self.led_size_samples:
            bad("led_size_samples", f"must be a square number (1, 4, 9, ...), got {self.led_size_samples!r}")
        if self.conductor_fresnel not in ("exact", "schlick"):
            bad("conductor_fresnel", f"must be 'exact' or 'schlick', got {self.conductor_fresnel!r}")
        if not isinstance(self.freeze_patterns, bool):
            bad("freeze_patterns", f"must be true or false, got {self.freeze_patterns!r}")
        if self.freeze_patterns and self.pattern_lr is not None:
            bad("pattern_lr", "has no patterns to train with freeze_patterns")
        if self.init is not None and (not isinstance(self.init, str) or not self.init):
            bad("init", f"must be a model folder, 'default' or null, got {self.init!r}")
        if not isinstance(self.device, str) or not (self.device in ("auto", "cpu") or self.device.startswith("cuda")):
            bad("device", f"must be 'auto', 'cpu' or 'cuda[:N]', got {self.device!r}")
        if self.network is not None and not isinstance(self.network, (dict, NetworkConfig)):
            bad("network", "must be a NetworkConfig, a dict of its fields, or null")

    def resolved(self, rig) -> TrainConfig:
        """A copy with the network configuration complete for ``rig`` and absent phases set to 0."""
        self.validate()
        if isinstance(self.network, NetworkConfig):
            net = self.network.to_dict()
        else:
            net = dict(self.network or {})
        if net.get("raw_inputs") is not None:
            raise FormatError("<train config>", "network.raw_inputs", "the trainer needs a pattern-mode network "
                              "(raw-input models are trained on measured data, not on rendered lumitexels)")
        if net.get("n_leds") not in (None, rig.n_leds):
            raise FormatError("<train config>", "network.n_leds",
                              f"is {net['n_leds']} but rig {rig.name!r} has {rig.n_leds} LEDs")
        net["n_leds"] = rig.n_leds
        net["noise_sigma"] = float(self.noise_sigma)
        if self.sensor_noise is not None:
            net["sensor_noise"] = self.sensor_noise.to_dict()
        else:
            net.pop("sensor_noise", None)
        branch = net.get("branch", "both")
        if branch == "sensitive":
            net.setdefault("m_insensitive", 0)
        elif branch == "insensitive":
            net.setdefault("m_sensitive", 0)
        try:
            netcfg = NetworkConfig.from_dict(net)
        except FormatError as e:
            raise FormatError("<train config>", f"network.{e.field}" if e.field else "network", e.problem) from None
        except TypeError as e:
            raise FormatError("<train config>", "network", str(e)) from None
        out = dataclasses.replace(self, network=netcfg, rig=str(self.rig))
        if netcfg.branch != "both":
            out.steps_sensitive = out.steps_insensitive = 0
        return out

    def phase_steps(self) -> dict[str, int]:
        return {"sensitive": self.steps_sensitive, "insensitive": self.steps_insensitive, "joint": self.steps_joint}

    @property
    def total_steps(self) -> int:
        return self.steps_sensitive + self.steps_insensitive + self.steps_joint


def split_steps(total: int, branch: str = "both") -> dict[str, int]:
    """A total step budget -> steps per phase: 1 : 1 : 3 like the paper (100K + 100K + 300K) for a
    two-branch model, everything in the joint phase for a single-branch model."""
    if branch != "both":
        return {"steps_sensitive": 0, "steps_insensitive": 0, "steps_joint": int(total)}
    s = round(total * PHASE_SHARES["sensitive"])
    i = round(total * PHASE_SHARES["insensitive"])
    return {"steps_sensitive": s, "steps_insensitive": i, "steps_joint": int(total) - s - i}
