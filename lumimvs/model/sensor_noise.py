"""A physical noise model of the pattern photographs, for training and held-out evaluation.

A capture does not measure ``B = W . c`` directly: it photographs the point under the scaled
positive and negative parts of each pattern (``lumimvs.model.patterns.split_patterns``) and
rebuilds ``B = max(W+) B+ - max(W-) B-``. Each photo carries its own camera noise, which the
rebuild scales by ``max(W+)`` / ``max(W-)`` and adds up, so a pattern whose positive and negative
photos nearly cancel keeps little signal. ``noisy_measurements`` models that, per photo:

* exposure: the photo's full scale is ``headroom`` times its brightest value over the batch
  (as ``lumimvs simulate`` sets it from probe views), so ``u = B+ / full scale`` is in ``[0, 1]``;
* per pixel, in full-scale units: shot noise ``sqrt(u / full_well)`` and read noise
  ``read_noise / full_well`` (Gaussian, as the simulator's ``_expose``), an optional relative
  noise ``relative_sigma * u`` (e.g. a path tracer's Monte Carlo noise) and, on a share
  ``outlier_share`` of the pixels, heavy-tailed outliers (Student-t of scale ``outlier_scale``)
  or salt (the pixel saturates at full scale);
* per photo: an optional gain error, a factor ``N(1, gain_sigma)``.

Every random draw is a standard variate independent of the patterns, scaled by functions of the
patterns (reparameterised), so the noisy measurements are differentiable with respect to the
pattern weights, exposure included. Without salt the noise has mean zero: ``E[rebuilt] = W . c``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import click
import torch

from lumimvs.cli_config import check_bounds
from lumimvs.cli_types import NON_NEGATIVE, POSITIVE, SHARE, bounded, finite
from lumimvs.errors import FormatError

OUTLIER_KINDS = ("student_t", "salt")

# Floor of a noise variance before its square root: a black photo without read noise would
# otherwise give sqrt(0), whose gradient is infinite.
_VAR_FLOOR = 1e-30


@dataclass(frozen=True)
class SensorNoiseConfig:
    """Parameters of the physical photo noise (``noisy_measurements``)."""

    full_well: float = bounded(20000.0, POSITIVE)
    """Electrons at the full-scale pixel value: shot noise of a pixel at ``u`` of full scale has
    std ``sqrt(u / full_well)`` (full-scale units). The simulator's default is 20000."""

    read_noise: float = bounded(3.0, NON_NEGATIVE)
    """Read noise, electrons (std): ``read_noise / full_well`` of full scale per pixel."""

    headroom: float = bounded(1.25, finite(1))
    """Exposure: a photo's full scale is this times its brightest value over the batch (``>= 1``; the
    simulator's ``exposure_headroom``)."""

    relative_sigma: float = bounded(0.0, NON_NEGATIVE)
    """Per-pixel noise proportional to the pixel value, ``u * N(0, relative_sigma)`` (0 = none): the
    Monte Carlo noise of a path-traced photo is roughly this."""

    gain_sigma: float = bounded(0.0, NON_NEGATIVE)
    """Per-photo multiplicative gain error ``N(1, gain_sigma)`` (0 = none). Each lumitexel of a batch
    stands for a pixel of another photo (random points at random views), so it is drawn per
    lumitexel and photo."""

    outlier_share: float = bounded(0.0, SHARE)
    """Share of the pixels (per photo) that are outliers (0 = none)."""

    outlier_kind: str = bounded("student_t", click.Choice(OUTLIER_KINDS))
    """``student_t``: an outlier pixel gets ``outlier_scale * t(outlier_dof)`` of full scale on top of
    its noise (mean 0); ``salt``: it reads full scale (1), as a hot or saturated pixel does."""

    outlier_scale: float = bounded(0.05, NON_NEGATIVE)
    """Scale of the Student-t outliers, in full-scale units."""

    outlier_dof: int = bounded(3, click.IntRange(min=3))
    """Degrees of freedom of the Student-t outliers, an integer ``>= 3`` (so their variance
    ``outlier_scale^2 dof / (dof - 2)`` is finite; drawn as a normal over a root mean of ``dof``
    squared normals)."""

    def __post_init__(self):
        self.validate()

    def validate(self, source: str = "<sensor noise config>") -> None:
        """Raise ``FormatError`` naming the offending field: each field's bounds (``check_bounds``)."""
        check_bounds(self, source)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Any, source: str = "<sensor noise config>") -> SensorNoiseConfig:
        if isinstance(d, SensorNoiseConfig):
            return d
        if not isinstance(d, dict):
            raise FormatError(source, None, "expected an object of sensor-noise fields")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise FormatError(source, unknown[0], f"unknown field (known: {sorted(known)})")
        obj = object.__new__(cls)  # validate with the caller's source in the message
        for f in dataclasses.fields(cls):
            object.__setattr__(obj, f.name, d.get(f.name, f.default))
        obj.validate(source)
        return obj

    def pixel_variance(self, u: torch.Tensor) -> torch.Tensor:
        """Variance (full-scale units squared) of a pixel at ``u`` of full scale, before the gain:
        shot + read + relative + Student-t outliers (the closed form the tests check)."""
        var = u / self.full_well + (self.read_noise / self.full_well) ** 2 + (self.relative_sigma * u) ** 2
        if self.outlier_kind == "student_t":
            var = var + self.outlier_share * self.outlier_scale ** 2 * self.outlier_dof / (self.outlier_dof - 2)
        return var

    def photo_variance(self, u: torch.Tensor) -> torch.Tensor:
        """Variance of a pixel at ``u`` after the gain error: ``g^2 u^2 + (1 + g^2) pixel_variance(u)``."""
        g2 = self.gain_sigma ** 2
        return g2 * u ** 2 + (1 + g2) * self.pixel_variance(u)


def _randn(shape, like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """Standard normals of ``shape`` from ``generator`` (drawn on its device, moved to ``like``'s)."""
    if generator is None:
        return torch.randn(shape, dtype=like.dtype, device=like.device)
    return torch.randn(shape, dtype=like.dtype, device=generator.device, generator=generator).to(like.device)


def _rand(shape, like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    if generator is None:
        return torch.rand(shape, dtype=like.dtype, device=like.device)
    return torch.rand(shape, dtype=like.dtype, device=generator.device, generator=generator).to(like.device)


def _student_t(shape, dof: int, like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """Student-t variates ``z / sqrt(chi2_dof / dof)``, the chi-square a sum of ``dof`` squared normals
    (torch's Gamma sampler takes no generator)."""
    chi2 = _randn((dof, *shape), like, generator).square().sum(0)
    return _randn(shape, like, generator) / torch.sqrt(chi2 / dof)


def photo_values(lumitexels: torch.Tensor, W: torch.Tensor):
    """Noiseless photos under the split patterns of ``W``.

    Returns ``(P, scales)``: ``P (..., 2m)`` the values under ``W+ / max(W+)`` (first ``m``) and
    ``W- / max(W-)`` (last ``m``), and ``scales (2m,)`` = ``max(W+), max(W-)``, both differentiable
    in ``W``; ``(scales * P)[:m] - (scales * P)[m:]`` is ``lumitexels @ W.T``. A part that is all
    zero (no negative entries) gives photos of 0 and scale 0.
    """
    parts = torch.cat([W.clamp_min(0), (-W).clamp_min(0)], dim=0)       # (2m, L)
    scales = parts.amax(dim=1)
    safe = torch.where(scales > 0, scales, torch.ones_like(scales))
    return (lumitexels @ parts.T) / safe, scales


def noisy_measurements(lumitexels: torch.Tensor, W: torch.Tensor, cfg: SensorNoiseConfig,
                       generator: torch.Generator | None = None) -> torch.Tensor:
    """Measurements ``(..., m)`` of ``lumitexels (..., L)`` under patterns ``W (m, L)``, rebuilt from
    noisy positive and negative photos (module docstring). Exposure is per photo over all leading
    axes. Differentiable in ``W`` and ``lumitexels``; the draws come from ``generator`` in a fixed
    order (pixel normals, then relative, outlier masks and values, gains), each drawn only when its
    option is on."""
    m = W.shape[0]
    P, scales = photo_values(lumitexels, W)                               # (..., 2m), (2m,)
    lead = tuple(range(P.dim() - 1))
    full = cfg.headroom * (P.amax(dim=lead) if lead else P)               # (2m,) full scale per photo
    safe_full = torch.where(full > 0, full, torch.ones_like(full))
    u = P / safe_full                                                     # fraction of full scale
    var = (u / cfg.full_well + (cfg.read_noise / cfg.full_well) ** 2).clamp_min(_VAR_FLOOR)
    noisy = u + torch.sqrt(var) * _randn(P.shape, P, generator)
    if cfg.relative_sigma > 0:
        noisy = noisy + cfg.relative_sigma * u * _randn(P.shape, P, generator)
    if cfg.outlier_share > 0:
        hit = _rand(P.shape, P, generator) < cfg.outlier_share
        if cfg.outlier_kind == "salt":
            noisy = torch.where(hit, torch.ones_like(noisy), noisy)
        else:
            t = _student_t(P.shape, cfg.outlier_dof, P, generator)
            noisy = noisy + hit.to(P.dtype) * cfg.outlier_scale * t
    if cfg.gain_sigma > 0:
        noisy = noisy * (1.0 + cfg.gain_sigma * _randn(P.shape, P, generator))
    B = noisy * (full * scales)                                           # photo values back in lumitexel units, times max(W+/-)
    return B[..., :m] - B[..., m:]

