"""``NetworkConfig``: the shape of a ``FeatureNet`` (branches, widths, code lengths, training noise),
its validation and its JSON form (the ``config`` of a model card)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import click
import numpy as np

from lumimvs.cli_config import check_bounds
from lumimvs.cli_types import bounded
from lumimvs.errors import FormatError
from lumimvs.model.sensor_noise import SensorNoiseConfig

BRANCHES = ("both", "sensitive", "insensitive")
#: Measurements of a branch; the bound keeps a forged card from allocating terabytes.
MEASUREMENTS = click.IntRange(0, 1 << 16)


@dataclass
class NetworkConfig:
    """Shape of a ``FeatureNet``. Give exactly one of ``n_leds`` (pattern mode) and ``raw_inputs``."""

    n_leds: int | None = None
    """Lumitexel length ``L`` (the rig's LED count); the input of the pattern layers. ``None`` in raw-input mode."""

    m_sensitive: int = bounded(3, MEASUREMENTS)
    """Measurements (= learned patterns) of the intensity-sensitive branch. The paper's text says 3,
    the authors' code used 5 (with ``m_insensitive=3``). 0 when that branch is absent. Unused in raw-input mode."""

    m_insensitive: int = bounded(5, MEASUREMENTS)
    """Measurements of the intensity-insensitive branch (paper's text: 5). 0 when absent. Unused in raw-input mode."""

    d_sensitive: int = 8
    """Code length ``d1`` of the intensity-sensitive branch."""

    d_insensitive: int = 8
    """Code length ``d2`` of the intensity-insensitive branch; the feature length is ``d1 + d2`` (16)."""

    sensitive_widths: tuple[int, ...] = (128, 256, 512, 1024, 1024, 512, 256, 64)
    """Hidden widths of the sensitive MLP; a last fc layer maps to ``d_sensitive`` (9 fc layers in all)."""

    insensitive_pre_widths: tuple[int, ...] = (128, 256, 128, 64, 8)
    """Widths of the insensitive fc layers before the view specification is concatenated (5 layers)."""

    insensitive_post_widths: tuple[int, ...] = (256, 512, 512, 256, 128)
    """Hidden widths of the insensitive fc layers after the concatenation; a last fc layer maps to ``d_insensitive``."""

    view_dim: int = 2
    """Length of the view specification (``[cos theta, sin theta]`` = 2; extra terms allowed)."""

    noise_sigma: float = 0.01
    """Std of the multiplicative ``N(1, sigma)`` measurement noise in training mode."""

    raw_inputs: int | None = None
    """Raw-input mode: no pattern layer; this many raw measurements (e.g. 96 DiLiGenT-MV lights) go into both branches."""

    leaky_slope: float = 0.2
    """Negative slope of the LeakyReLU between fc layers (not after a branch's last layer)."""

    input_scale: float | None = None
    """Fixed factor applied to the measurements where they enter the branch MLPs (not part of the
    measurement itself, so exported patterns and ``measure`` stay physical). A lumitexel entry is
    about ``1/L`` (a white point under full-on light measures about 1), so a unit-norm pattern
    measures about ``1/sqrt(L)`` (0.006 on the paper rig): far below the view specification's
    scale, which makes the intensity-sensitive branch learn slowly with Adam at lr 1e-4 (measured:
    docs/results.md, "Training", the input scale). ``None`` (default) means
    ``sqrt(n_leds)`` in pattern mode and 1 in raw-input mode; ``effective_input_scale`` resolves it.
    The insensitive branch L2-normalises its measurements, so only the sensitive branch is affected."""

    branch: str = bounded("both", click.Choice(BRANCHES))
    """Which branches the model has: ``"both"`` (two branches + combine), ``"sensitive"`` or
    ``"insensitive"`` (a single branch, for the ablation of the paper's Table 1)."""

    sensor_noise: SensorNoiseConfig | None = None
    """Training noise of the pattern layers: ``None`` (default) multiplies the measurements by
    ``N(1, noise_sigma)``; a ``SensorNoiseConfig`` (or a dict of its fields) rebuilds them from
    noisy positive and negative photos instead (``lumimvs.model.sensor_noise``). Pattern mode only;
    left out of ``to_dict`` when ``None``, so older cards and run configurations read the same."""

    def __post_init__(self):
        for name in ("sensitive_widths", "insensitive_pre_widths", "insensitive_post_widths"):
            setattr(self, name, tuple(getattr(self, name)))  # lists from JSON
        if self.sensor_noise is not None and not isinstance(self.sensor_noise, SensorNoiseConfig):
            try:
                self.sensor_noise = SensorNoiseConfig.from_dict(self.sensor_noise)
            except FormatError as e:
                raise FormatError("<network config>", f"sensor_noise.{e.field}" if e.field else "sensor_noise",
                                  e.problem) from None
        self.validate()

    def validate(self) -> None:
        """Raise ``FormatError`` naming the offending field (``check_bounds``: the bounds of the fields
        that have options)."""
        def bad(fld, problem):
            raise FormatError("<network config>", fld, problem)

        def pos_int(fld, v, most=1 << 16):  # the bound keeps a forged card from allocating terabytes
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= most:
                bad(fld, f"must be a positive integer up to {most}, got {v!r}")

        check_bounds(self, "<network config>")
        if (self.n_leds is None) == (self.raw_inputs is None):
            bad("n_leds", "give exactly one of n_leds (pattern mode) and raw_inputs (raw-input mode)")
        if self.n_leds is not None:
            pos_int("n_leds", self.n_leds, most=1 << 22)
            for fld, present in (("m_sensitive", self.has_sensitive), ("m_insensitive", self.has_insensitive)):
                v = getattr(self, fld)
                if present and v == 0:
                    bad(fld, f"the {fld[2:]} branch needs at least one measurement")
                if not present and v != 0:
                    bad(fld, f"must be 0 when branch={self.branch!r} (that branch is absent)")
        else:
            pos_int("raw_inputs", self.raw_inputs)
        for fld in ("d_sensitive", "d_insensitive", "view_dim"):
            pos_int(fld, getattr(self, fld))
        for fld in ("sensitive_widths", "insensitive_pre_widths", "insensitive_post_widths"):
            for w in getattr(self, fld):
                pos_int(fld, w)
        if not (isinstance(self.noise_sigma, (int, float)) and 0 <= self.noise_sigma < 1):
            bad("noise_sigma", f"must be in [0, 1), got {self.noise_sigma!r}")
        if not (isinstance(self.leaky_slope, (int, float)) and 0 <= self.leaky_slope < 1):
            bad("leaky_slope", f"must be in [0, 1), got {self.leaky_slope!r}")
        if self.input_scale is not None and not (
                isinstance(self.input_scale, (int, float)) and not isinstance(self.input_scale, bool)
                and np.isfinite(self.input_scale) and self.input_scale > 0):
            bad("input_scale", f"must be a positive number or null, got {self.input_scale!r}")
        if self.sensor_noise is not None and self.raw_mode:
            bad("sensor_noise", "needs a pattern-mode network (raw inputs have no pos/neg photos)")

    @property
    def has_sensitive(self) -> bool:
        return self.branch in ("both", "sensitive")

    @property
    def has_insensitive(self) -> bool:
        return self.branch in ("both", "insensitive")

    @property
    def effective_input_scale(self) -> float:
        """``input_scale`` resolved: ``sqrt(n_leds)`` (pattern mode) or 1 (raw-input mode) when ``None``."""
        if self.input_scale is not None:
            return float(self.input_scale)
        return 1.0 if self.raw_mode else float(np.sqrt(self.n_leds))

    @property
    def raw_mode(self) -> bool:
        return self.raw_inputs is not None

    @property
    def n_measurements(self) -> int:
        """Measurements per pixel per view: the number of patterns (pattern mode) or ``raw_inputs``."""
        return self.raw_inputs if self.raw_mode else self.m_sensitive + self.m_insensitive

    def out_dim(self, branch: str | None = None) -> int:
        """Feature length of ``branch`` (default: the model's output)."""
        branch = branch or self.branch
        return {"both": self.d_sensitive + self.d_insensitive, "sensitive": self.d_sensitive,
                "insensitive": self.d_insensitive}[branch]

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        if d["sensor_noise"] is None:
            del d["sensor_noise"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NetworkConfig:
        if not isinstance(d, dict):
            raise FormatError("<network config>", None, "expected an object")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise FormatError("<network config>", unknown[0], f"unknown field (known: {sorted(known)})")
        return cls(**d)
