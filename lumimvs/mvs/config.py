"""PatchMatch options and result (COLMAP's names and defaults where COLMAP has the option); the
algorithm and what every option does are described in ``lumimvs.mvs.patchmatch``."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple

import click
import torch

from lumimvs.cli_config import check_bounds
from lumimvs.cli_types import MAX_VIEWS, NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, POSITIVE_INT, bounded, finite
from lumimvs.errors import LumimvsError
from lumimvs.mvs.backends import backend_names

MAX_COST = 2.0
#: A triangulation angle, degrees.
ANGLE = finite(0, 180)
#: Iterations of a pass (1000 is far past convergence: COLMAP's default is 5).
ITERATIONS = click.IntRange(0, 1000)


@dataclass
class PatchMatchConfig:
    """PatchMatch options (COLMAP's names and defaults where COLMAP has the option)."""

    depth_min: float | None = bounded(None, POSITIVE)
    """Smallest depth (camera z, mm) of a hypothesis; None: from ``working_volume_*`` per view."""
    depth_max: float | None = bounded(None, POSITIVE)
    """Largest depth (camera z, mm); None: from ``working_volume_*`` per view."""
    working_volume_min: tuple[float, float, float] = (-75.0, -75.0, -30.0)
    """Lower corner of the working volume in the world (turntable) frame, mm (lumimvs)."""
    working_volume_max: tuple[float, float, float] = (75.0, 75.0, 120.0)
    """Upper corner of the working volume, mm. As the object turns, the depth range of a view covers
    the volume swept around the turntable axis (+z) (lumimvs)."""
    window_radius: int = bounded(5, click.IntRange(0, 32))
    """Half size of the matching window in pixels (COLMAP 5)."""
    window_step: int = bounded(2, click.IntRange(1, 16))
    """Step between window samples in pixels (lumimvs 2, COLMAP 1): every other row and column of
    the window, as Gipuma samples it: 36 instead of 121 samples at radius 5, faster and no less
    accurate (docs/results.md, "Window sampling")."""
    sigma_spatial: float = -1.0
    """Spatial sigma of the bilateral weights in pixels; <= 0 means ``window_radius`` (COLMAP -1)."""
    sigma_color: float = bounded(0.2, POSITIVE)
    """Colour sigma of the bilateral weights, in image units (COLMAP 0.2 for grey values in [0, 1])."""
    mean_sigma: float | None = bounded(None, NON_NEGATIVE)
    """Relative to the reference image's RMS channel deviation (inside its mask); > 0 adds
    ``1 - exp(-|m_src - m_ref|^2 / (2 C (mean_sigma * rms)^2))`` to each source's ``1 - NCC``,
    ``m`` the bilateral-weighted window means of the C channels; 0: NCC only, as COLMAP (lumimvs).
    NCC ignores a window's mean, so on the smooth feature fields of a textureless object a window
    shifted along the feature gradient still scores NCC ~ 1; features made to be the same in every
    view make the means themselves evidence -- photos under view-dependent highlights or another
    exposure do not. ``None``: ``lumimvs reconstruct`` picks 0.5 for learned features and 0 for
    photos (``pipeline.resolve_patchmatch``); here None means 0. The filter's ``filter_min_ncc``
    test applies to the sum. The sweep that chose 0.5: docs/results.md, "The cost for learned
    features, and the source views"."""
    min_triangulation_angle: float = bounded(1.0, ANGLE)
    """Degrees; sources with a smaller triangulation angle at the hypothesis point get the max cost."""
    incident_angle_sigma: float = 0.9
    """COLMAP's incident-angle prior of view selection; unused (a hard back-facing test instead)."""
    num_iterations: int = bounded(5, ITERATIONS)
    """Iterations; one iteration = a red and a black checkerboard pass (COLMAP 5 sweeps)."""
    geom_consistency: bool = True
    """Run a geometric-consistency pass after the photometric pass (COLMAP True)."""
    geom_num_iterations: int | None = bounded(None, ITERATIONS)
    """Iterations of the geometric pass, which starts from the photometric maps; None:
    ``num_iterations`` (COLMAP). Fewer trade completeness for time (docs/results.md, "`lumimvs
    demo`")."""
    geom_consistency_regularizer: float = bounded(0.3, NON_NEGATIVE)
    """Weight of the forward-backward reprojection error (pixels) in the geometric cost (COLMAP 0.3)."""
    geom_consistency_max_cost: float = bounded(3.0, NON_NEGATIVE)
    """Clamp of the forward-backward error term, pixels (COLMAP 3)."""
    filter: bool = True
    """Filter the final maps (COLMAP True)."""
    filter_min_ncc: float = 0.1
    """A source counts as consistent only with NCC >= this (COLMAP 0.1)."""
    filter_min_triangulation_angle: float = bounded(3.0, ANGLE)
    """Degrees; a source counts as consistent only at least this triangulation angle (COLMAP 3)."""
    filter_min_num_consistent: int = bounded(2, NON_NEGATIVE_INT)
    """Keep a pixel with at least this many consistent sources (COLMAP 2)."""
    filter_geom_consistency_max_cost: float = bounded(1.0, NON_NEGATIVE)
    """Geometric pass: a consistent source has a forward-backward error <= this, pixels (COLMAP 1)."""
    num_source_views: int = bounded(6, click.IntRange(1, MAX_VIEWS - 1))
    """Source views per reference view: the nearest by optical-axis angle (lumimvs). On a 24-view
    turntable 6 reach +-45 deg: the wider baselines give more depth precision per pixel of matching
    error (docs/results.md, "The cost for learned features, and the source views")."""
    top_k_views: int = bounded(3, POSITIVE_INT)
    """Multi-view cost = mean of the k best per-source costs (lumimvs; replaces view selection).
    The best 3 of 6 against all 6, per scene: docs/results.md, "Which sources make the cost, per
    scene"."""
    view_selection: str = bounded("hypothesis", click.Choice(["hypothesis", "pixel"]))
    """Whose k best sources make the mean: ``"hypothesis"`` -- each hypothesis its own (lumimvs'
    first rule); ``"pixel"`` -- those of the pixel's current hypothesis, shared by every
    hypothesis the pixel tries in a half-pass (COLMAP's view selection is per pixel, too), so that
    a wrong depth cannot pick the k sources where it happens to match. Per pixel was worse on the
    brushed torus, so the default stays (docs/results.md, "Which sources make the cost, per scene")."""
    cost_truncation: float | None = bounded(None, POSITIVE)
    """Each source's photometric cost is clamped at this before the top-k mean (lumimvs; ``None``:
    no clamp, i.e. the maximum cost 2). A clamped source (occluded, or seen at a grazing angle)
    costs every hypothesis the same, so it no longer pulls the mean of all sources. Not better
    than the best 3 (docs/results.md, "Which sources make the cost, per scene")."""
    propagation_distances: tuple[int, ...] = bounded((1, 5), POSITIVE_INT)
    """Odd pixel distances of the up/down/left/right propagation neighbours (lumimvs; Gipuma's pattern)."""
    depth_perturbation: float = bounded(0.1, NON_NEGATIVE)
    """First-iteration depth perturbation, a fraction of the depth range; halved every iteration."""
    normal_perturbation: float = bounded(0.5, NON_NEGATIVE)
    """First-iteration normal perturbation (std of a Gaussian added to the unit normal); halved likewise."""
    min_variance: float = bounded(1e-8, NON_NEGATIVE)
    """Windows whose summed channel variance (ref or source) is below this get the max cost."""
    chunk_size: int = bounded(512, POSITIVE_INT)
    """Pixels evaluated at once; memory ~ chunk_size * window pixels * sources * (C + 4) * 4 bytes * ~4
    (~40 MB at the defaults). 512 measured fastest on the CPU (larger chunks cost page faults: 2048 was
    1.75x slower); raise it on a GPU."""
    seed: int = bounded(0, NON_NEGATIVE_INT)
    """Seed of the random initialisation and refinement."""
    backend: str = "auto"
    """Cost kernel: "torch" (batched tensor ops, any device), "numba" (fused CPU kernel of
    ``lumimvs.mvs.kernels``, CPU tensors only; its threads follow ``torch.get_num_threads()``) or
    "auto" (numba for CPU tensors, torch elsewhere). The two agree up to float rounding (lumimvs)."""

    def __post_init__(self):
        check_bounds(self)  # each field's own bounds, those of its option; the rules over several fields follow
        if any(d % 2 == 0 for d in self.propagation_distances):
            raise LumimvsError("PatchMatchConfig: propagation_distances must be odd positive integers "
                               "(neighbours of the other checkerboard colour)")
        if (self.depth_min is None) != (self.depth_max is None):
            raise LumimvsError("PatchMatchConfig: give both depth_min and depth_max, or neither")
        if self.depth_min is not None and not (0 < self.depth_min < self.depth_max):
            raise LumimvsError(f"PatchMatchConfig: need 0 < depth_min < depth_max, got {self.depth_min}, {self.depth_max}")
        if self.backend != "auto" and self.backend not in backend_names():
            raise LumimvsError(f"PatchMatchConfig: backend must be 'auto' or one of {', '.join(map(repr, backend_names()))}, "
                               f"got {self.backend!r}")

    @property
    def effective_sigma_spatial(self) -> float:
        return float(self.sigma_spatial if self.sigma_spatial > 0 else max(self.window_radius, 1))

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class PatchMatchResult(NamedTuple):
    depth: torch.Tensor
    """(H, W) camera z in mm; 0 where there is no (or a filtered) estimate."""
    normal: torch.Tensor
    """(3, H, W) unit normals in the reference camera frame (0 where depth is 0)."""
    cost: torch.Tensor
    """(H, W) multi-view cost of the final hypothesis (MAX_COST where there is none)."""
