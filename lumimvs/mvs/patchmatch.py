"""Multi-channel PatchMatch stereo in PyTorch (COLMAP's algorithm, Schönberger et al. ECCV 2016).

Every reference pixel carries a plane hypothesis: a depth (camera z, mm) and a unit normal in the
reference camera frame (OpenCV axes, pointing towards the camera). The cost of a hypothesis against
one source view is ``1 - NCC`` where NCC is the bilateral-weighted, multi-channel normalised cross
correlation of the paper (Kang et al. 2021)::

    NCC = sum_c cov_c / sqrt(sum_c var_ref_c * sum_c var_src_c)

over a ``(2 r / step + 1)^2`` window; the source window is sampled (bilinearly, ``grid_sample``)
through the homography induced by the hypothesis plane. The weights are COLMAP's bilateral weights
computed on the reference image only, ``exp(-d_xy^2 / (2 sigma_spatial^2) - d_col^2 / (2
sigma_color^2))`` with ``d_col^2`` the channel-mean squared difference to the centre pixel (for
``C = 1`` exactly COLMAP's grey-value difference).

Schedule: random initialisation in ``[depth_min, depth_max]`` with random normals facing the
camera, then ``num_iterations`` iterations, each a red pass and a black pass over a checkerboard.
In a pass every pixel of one colour (a) takes the plane of each of its propagation neighbours
(which all have the other colour, see ``propagation_distances``) re-intersected with its own ray,
keeps the best of those and its own, then (b) tries four refinement hypotheses (random, perturbed
depth and normal, perturbed normal only, perturbed depth only) with perturbations halved at every
iteration, keeping the best. A photometric pass over all views is followed (``geom_consistency``)
by a geometric pass that starts from the photometric maps and adds COLMAP's forward-backward
reprojection term; then the maps are filtered.

Why red-black instead of COLMAP's sweeps: COLMAP sweeps the image top-to-bottom, bottom-to-top,
left-to-right and right-to-left, each pixel of a column using the updated neighbour before it, so a
good hypothesis travels across the whole image in one sweep -- but the sweep is inherently
sequential along its direction, which suits a CUDA thread per column and is hopeless as a Python
loop. A red-black (checkerboard) scheme (Galliani et al. ICCV 2015 "Gipuma", also ACMH) updates
half of the pixels at once from the other half, which is exactly the data-parallel shape PyTorch
executes well on a CPU or a GPU. Hypotheses travel fewer pixels per iteration, which is compensated
by the far propagation neighbours (distance 5 by default, as Gipuma) and by evaluating several
refinement hypotheses per pass.

Source views and the multi-view cost (a documented top-k rule instead of COLMAP's probabilistic
view selection): the ``num_source_views`` views whose optical axes are closest in angle to the
reference's (for a turntable: the nearest views on each side), among those with at least
``min_triangulation_angle`` between axes. A hypothesis' multi-view cost is the mean of the
``top_k_views`` smallest per-source costs; a source whose projection of the hypothesis point is
outside its image (or mask) or behind it, whose triangulation angle at the point is below
``min_triangulation_angle``, that sees the back of the plane, or whose window variance is below
``min_variance`` gets the maximum cost 2 (plus the geometric maximum in the geometric pass).
Taking the best k makes the cost robust to a source where the point is occluded.

Differences from COLMAP (in addition to the two above):

- images are C-channel float tensors, not 8-bit grey; the bilateral colour distance is the
  channel-mean squared difference, and NCC is the paper's multi-channel form;
- for learned features the per-source cost adds a window-mean term to ``1 - NCC``
  (``mean_sigma``): features that are the same in every view make their absolute values
  evidence, which NCC discards (on a textureless object it is most of the evidence);
- ``num_samples``, ``ncc_sigma`` and ``incident_angle_sigma`` parametrise COLMAP's view-selection
  likelihood, which is replaced by the top-k rule; they are kept for configuration compatibility and
  unused (the incident angle enters as a hard back-facing test);
- the propagated depth is the neighbour's plane re-intersected with the pixel's ray, as COLMAP; it
  is rejected when it leaves ``[depth_min, depth_max]`` or the plane does not face the camera;
- the forward-backward error reads the source depth at the nearest pixel;
- filtering counts the sources consistent at the final hypothesis (photometric cost <= 1 -
  filter_min_ncc, triangulation angle >= filter_min_triangulation_angle, forward-backward error <=
  filter_geom_consistency_max_cost in the geometric pass) and zeroes depth and normal of pixels with
  fewer than ``filter_min_num_consistent``; COLMAP's consistency graph is not written;
- ``max_image_size``, ``gpu_index``, ``cache_size`` do not exist: resize the inputs yourself, and the
  device follows the input tensors.

Backends (``PatchMatchConfig.backend``): the cost is computed either by the batched torch code of
this module (any device) or, for CPU tensors (the default ``"auto"``), by the fused numba kernel of
``lumimvs.mvs.kernels`` (one pass per pixel and hypothesis: homography, bilinear samples and the
weighted sums of all sources, without the torch path's per-chunk temporaries). Everything else
(schedule, random numbers, selection) is this module's torch code, so both backends try the same
hypotheses and agree up to float rounding (the kernel accumulates in float64).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from lumimvs.errors import LumimvsError

MAX_COST = 2.0


@dataclass
class PatchMatchConfig:
    """PatchMatch options (COLMAP's names and defaults where COLMAP has the option)."""

    depth_min: float | None = None
    """Smallest depth (camera z, mm) of a hypothesis; None: from ``working_volume_*`` per view."""
    depth_max: float | None = None
    """Largest depth (camera z, mm); None: from ``working_volume_*`` per view."""
    working_volume_min: tuple[float, float, float] = (-75.0, -75.0, -30.0)
    """Lower corner of the working volume in the world (turntable) frame, mm (lumimvs)."""
    working_volume_max: tuple[float, float, float] = (75.0, 75.0, 120.0)
    """Upper corner of the working volume, mm. As the object turns, the depth range of a view covers
    the volume swept around the turntable axis (+z) (lumimvs)."""
    window_radius: int = 5
    """Half size of the matching window in pixels (COLMAP 5)."""
    window_step: int = 2
    """Step between window samples in pixels (lumimvs 2, COLMAP 1): every other row and column of
    the window, as Gipuma (Galliani et al. 2015) samples it -- 36 instead of 121 samples at radius
    5. Measured on the glossy-blob capture (256 x 188, 24 views, features): 2.4x faster, and
    accuracy / completeness at 1 mm 74.7 / 24.4 % against 71.3 / 23.1 % with step 1."""
    sigma_spatial: float = -1.0
    """Spatial sigma of the bilateral weights in pixels; <= 0 means ``window_radius`` (COLMAP -1)."""
    sigma_color: float = 0.2
    """Colour sigma of the bilateral weights, in image units (COLMAP 0.2 for grey values in [0, 1])."""
    mean_sigma: float | None = None
    """Relative to the reference image's RMS channel deviation (inside its mask); > 0 adds
    ``1 - exp(-|m_src - m_ref|^2 / (2 C (mean_sigma * rms)^2))`` to each source's ``1 - NCC``,
    ``m`` the bilateral-weighted window means of the C channels; 0: NCC only, as COLMAP (lumimvs).
    NCC ignores a window's mean, so on the smooth feature fields of a textureless object a window
    shifted along the feature gradient still scores NCC ~ 1; features made to be the same in every
    view make the means themselves evidence -- photos under view-dependent highlights or another
    exposure do not. ``None``: ``lumimvs reconstruct`` picks 0.5 for learned features and 0 for
    photos (``pipeline.resolve_patchmatch``); here None means 0. The filter's ``filter_min_ncc``
    test applies to the sum. Measured on the glossy-blob capture (512 x 375, 24 views, 6 sources,
    learned features), accuracy / completeness at 1 mm: 0 (NCC only) 77.8 / 74.0 %, 0.06 85.5 /
    77.1 %, 0.12 86.5 / 84.2 %, 0.24 90.5 / 87.0 %, 0.48 94.3 / 88.9 %, 0.96 89.0 / 85.4 %, 2.0
    81.5 / 78.6 % (the values up to 0.48 were run as absolute sigmas, converted with the views'
    RMS of 2.45-2.63)."""
    min_triangulation_angle: float = 1.0
    """Degrees; sources with a smaller triangulation angle at the hypothesis point get the max cost."""
    incident_angle_sigma: float = 0.9
    """COLMAP's incident-angle prior of view selection; unused (a hard back-facing test instead)."""
    num_iterations: int = 5
    """Iterations; one iteration = a red and a black checkerboard pass (COLMAP 5 sweeps)."""
    geom_consistency: bool = True
    """Run a geometric-consistency pass after the photometric pass (COLMAP True)."""
    geom_num_iterations: int | None = None
    """Iterations of the geometric pass, which starts from the photometric maps; None:
    ``num_iterations`` (COLMAP). Fewer trade completeness for time. Measured from the same
    photometric maps (512 x 375, 24 views), accuracy / completeness at 1 mm with 5 and 2: learned
    features on glossy-blob 94.3 / 88.7 % and 94.9 / 88.3 % (1: 94.7 / 88.0 %), on concave-bowl
    90.2 / 52.8 and 92.1 / 52.4 %, on brushed-torus 39.4 / 22.0 and 39.0 / 19.7 %, glossy-blob
    with 5 % measurement noise 94.2 / 85.2 and 94.8 / 84.0 %; fullon 16.2 / 4.3 and 14.8 / 3.5 %,
    albedo-normal 30.1 / 13.8 and 29.8 / 12.9 %. 2 iterations take 0.4 x the time of 5."""
    geom_consistency_regularizer: float = 0.3
    """Weight of the forward-backward reprojection error (pixels) in the geometric cost (COLMAP 0.3)."""
    geom_consistency_max_cost: float = 3.0
    """Clamp of the forward-backward error term, pixels (COLMAP 3)."""
    filter: bool = True
    """Filter the final maps (COLMAP True)."""
    filter_min_ncc: float = 0.1
    """A source counts as consistent only with NCC >= this (COLMAP 0.1)."""
    filter_min_triangulation_angle: float = 3.0
    """Degrees; a source counts as consistent only at least this triangulation angle (COLMAP 3)."""
    filter_min_num_consistent: int = 2
    """Keep a pixel with at least this many consistent sources (COLMAP 2)."""
    filter_geom_consistency_max_cost: float = 1.0
    """Geometric pass: a consistent source has a forward-backward error <= this, pixels (COLMAP 1)."""
    num_source_views: int = 6
    """Source views per reference view: the nearest by optical-axis angle (lumimvs). On a 24-view
    turntable 6 reach +-45 deg: the wider baselines give more depth precision per pixel of matching
    error. Measured on the glossy-blob capture (512 x 375, learned features, NCC only): accuracy /
    completeness at 1 mm 76.0 / 61.5 % with 4 sources (top 2), 77.8 / 74.0 % with 6 (top 3)."""
    top_k_views: int = 3
    """Multi-view cost = mean of the k best per-source costs (lumimvs; replaces view selection).
    Measured with learned features at 6 sources (docs/results.md), accuracy / completeness at 1
    mm: the best 3 give 95.9 / 90.4 % on the glossy blob, 90.2 / 49.4 % on the concave bowl and
    45.6 / 21.7 % on the brushed torus; all 6 give 93.5 / 72.9, 74.2 / 31.1 and 59.9 / 38.0 %."""
    view_selection: str = "hypothesis"
    """Whose k best sources make the mean: ``"hypothesis"`` -- each hypothesis its own (lumimvs'
    first rule); ``"pixel"`` -- those of the pixel's current hypothesis, shared by every
    hypothesis the pixel tries in a half-pass (COLMAP's view selection is per pixel, too), so that
    a wrong depth cannot pick the k sources where it happens to match. Measured on the brushed
    torus (learned features, 6 sources, best 3; docs/results.md): accuracy / completeness at 1 mm
    45.5 / 16.9 % per pixel against 45.6 / 21.7 % per hypothesis, so the default stays."""
    cost_truncation: float | None = None
    """Each source's photometric cost is clamped at this before the top-k mean (lumimvs; ``None``:
    no clamp, i.e. the maximum cost 2). A clamped source (occluded, or seen at a grazing angle)
    costs every hypothesis the same, so it no longer pulls the mean of all sources. Measured with
    the mean of all 6 sources, clamped at 0.6: between the best 3 and the unclamped mean of 6 on
    the torus, below the best 3 on the blob and the bowl (docs/results.md)."""
    propagation_distances: tuple[int, ...] = (1, 5)
    """Odd pixel distances of the up/down/left/right propagation neighbours (lumimvs; Gipuma's pattern)."""
    depth_perturbation: float = 0.1
    """First-iteration depth perturbation, a fraction of the depth range; halved every iteration."""
    normal_perturbation: float = 0.5
    """First-iteration normal perturbation (std of a Gaussian added to the unit normal); halved likewise."""
    min_variance: float = 1e-8
    """Windows whose summed channel variance (ref or source) is below this get the max cost."""
    chunk_size: int = 512
    """Pixels evaluated at once; memory ~ chunk_size * window pixels * sources * (C + 4) * 4 bytes * ~4
    (~40 MB at the defaults). 512 measured fastest on the CPU (larger chunks cost page faults: 2048 was
    1.75x slower); raise it on a GPU."""
    seed: int = 0
    """Seed of the random initialisation and refinement."""
    backend: str = "auto"
    """Cost kernel: "torch" (batched tensor ops, any device), "numba" (fused CPU kernel of
    ``lumimvs.mvs.kernels``, CPU tensors only; its threads follow ``torch.get_num_threads()``) or
    "auto" (numba for CPU tensors, torch elsewhere). The two agree up to float rounding (lumimvs)."""

    def __post_init__(self):
        if self.mean_sigma is not None and self.mean_sigma < 0:
            raise LumimvsError("PatchMatchConfig: mean_sigma must be >= 0 (0: off)")
        if self.window_radius < 0 or self.window_step < 1:
            raise LumimvsError("PatchMatchConfig: window_radius must be >= 0 and window_step >= 1")
        if any(d < 1 or d % 2 == 0 for d in self.propagation_distances):
            raise LumimvsError("PatchMatchConfig: propagation_distances must be odd positive integers "
                               "(neighbours of the other checkerboard colour)")
        if self.num_iterations < 0 or (self.geom_num_iterations is not None and self.geom_num_iterations < 0):
            raise LumimvsError("PatchMatchConfig: num_iterations and geom_num_iterations must be >= 0")
        if self.view_selection not in ("hypothesis", "pixel"):
            raise LumimvsError(f"PatchMatchConfig: view_selection must be 'hypothesis' or 'pixel', got {self.view_selection!r}")
        if self.cost_truncation is not None and not self.cost_truncation > 0:
            raise LumimvsError("PatchMatchConfig: cost_truncation must be > 0 (or None: off)")
        if self.top_k_views < 1 or self.num_source_views < 1:
            raise LumimvsError("PatchMatchConfig: num_source_views and top_k_views must be >= 1")
        if (self.depth_min is None) != (self.depth_max is None):
            raise LumimvsError("PatchMatchConfig: give both depth_min and depth_max, or neither")
        if self.depth_min is not None and not (0 < self.depth_min < self.depth_max):
            raise LumimvsError(f"PatchMatchConfig: need 0 < depth_min < depth_max, got {self.depth_min}, {self.depth_max}")
        if self.backend not in ("auto", "torch", "numba"):
            raise LumimvsError(f"PatchMatchConfig: backend must be 'auto', 'torch' or 'numba', got {self.backend!r}")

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


# ----------------------------------------------------------------------------------- geometry
def window_offsets(radius: int, step: int) -> list[tuple[int, int]]:
    """(dy, dx) offsets of the matching window, row-major."""
    r = range(-radius, radius + 1, step)
    return [(dy, dx) for dy in r for dx in r]


def relative_pose(cam_from_object_ref: np.ndarray, cam_from_object_src: np.ndarray) -> np.ndarray:
    """``src_from_ref`` (4, 4)."""
    return np.asarray(cam_from_object_src, np.float64) @ np.linalg.inv(np.asarray(cam_from_object_ref, np.float64))


def depth_range_from_volume(cam_from_object: np.ndarray, lo=(-75.0, -75.0, -30.0), hi=(75.0, 75.0, 120.0),
                            turntable: bool = True, margin: float = 0.02) -> tuple[float, float]:
    """Depth range (camera z) of a working volume seen by a view.

    With ``turntable`` the volume is the box ``lo..hi`` in the world frame swept around +z (the
    object turns), i.e. a cylinder of radius ``max |x|, |y|`` corner distance; the range is that of
    its bounding points in the camera, widened by ``margin`` (relative).
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if turntable:
        R = float(np.max(np.hypot(np.stack([lo[0], hi[0]])[:, None], np.stack([lo[1], hi[1]])[None, :])))
        a = np.linspace(0, 2 * np.pi, 73)
        ring = np.stack([R * np.cos(a), R * np.sin(a)], -1)
        pts = np.concatenate([np.c_[ring, np.full(len(a), z)] for z in (lo[2], hi[2])])
    else:
        pts = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    T = np.asarray(cam_from_object, float)
    z = pts @ T[2, :3] + T[2, 3]
    zmin, zmax = float(z.min()), float(z.max())
    if zmax <= 0:
        raise LumimvsError("the working volume is behind the camera")
    zmin = max(zmin, 1e-3 * zmax)
    return zmin * (1 - margin), zmax * (1 + margin)


def select_source_views(cams_from_object: Sequence[np.ndarray], ref_index: int, num: int,
                        min_angle_deg: float = 1.0) -> list[int]:
    """The ``num`` views whose optical axes (object frame) are closest in angle to the reference's.

    Views within ``min_angle_deg`` of the reference axis are skipped (no baseline); ties are broken
    by index. For a turntable this gives the nearest views on each side.
    """
    axes = [np.linalg.inv(np.asarray(T, float))[:3, :3] @ np.array([0.0, 0, 1]) for T in cams_from_object]
    ang = []
    for i, a in enumerate(axes):
        if i == ref_index:
            continue
        d = math.degrees(math.acos(float(np.clip(a @ axes[ref_index], -1, 1))))
        if d >= min_angle_deg:
            ang.append((round(d, 6), i))
    ang.sort()
    return [i for _, i in ang[:num]]


# ----------------------------------------------------------------------------------- context
class _Context:
    """Everything one reference view needs, as tensors on the images' device."""

    def __init__(self, images, K, cams_from_object, ref_index, source_indices, config: PatchMatchConfig,
                 masks=None, source_depths=None):
        ref = images[ref_index]
        self.device, self.dtype = ref.device, ref.dtype
        self.cfg = config
        self.C, self.H, self.W = ref.shape
        self.ref = ref
        self.src = [images[s] for s in source_indices]
        self.src_stack = torch.stack(self.src)  # (S, C, H, W)
        self.S = len(self.src)
        K = np.asarray(K, np.float64)
        self.K = torch.as_tensor(K, dtype=self.dtype, device=self.device)
        self.Kinv = torch.as_tensor(np.linalg.inv(K), dtype=self.dtype, device=self.device)
        # K followed by the pixel -> grid_sample coordinate map (align_corners=True): rows
        # [2/(W-1) K0 - K2, 2/(H-1) K1 - K2, K2], so that x / z is directly the grid coordinate
        Wd, Hd = max(ref.shape[2] - 1, 1), max(ref.shape[1] - 1, 1)
        Kg = np.stack([2 / Wd * K[0] - K[2], 2 / Hd * K[1] - K[2], K[2]])
        self.K_grid = torch.as_tensor(Kg, dtype=self.dtype, device=self.device)
        Tr = np.asarray(cams_from_object[ref_index], np.float64)
        rel = [relative_pose(Tr, cams_from_object[s]) for s in source_indices]
        self.R = torch.as_tensor(np.stack([r[:3, :3] for r in rel]), dtype=self.dtype, device=self.device)
        self.t = torch.as_tensor(np.stack([r[:3, 3] for r in rel]), dtype=self.dtype, device=self.device)
        # source centres in the reference camera frame: -R^T t
        self.centers = -(self.R.transpose(1, 2) @ self.t[:, :, None])[:, :, 0]
        self.ref_mask = None if masks is None else masks[ref_index].to(self.device).bool()
        self.src_masks = None if masks is None else [masks[s].to(self.device).bool() for s in source_indices]
        self.src_depths = None
        if source_depths is not None:
            self.src_depths = [torch.as_tensor(source_depths[s]).to(device=self.device, dtype=self.dtype)
                               for s in source_indices]
        off = window_offsets(config.window_radius, config.window_step)
        self.offy = torch.tensor([o[0] for o in off], device=self.device)
        self.offx = torch.tensor([o[1] for o in off], device=self.device)
        ss = config.effective_sigma_spatial
        d2 = (self.offy.to(self.dtype) ** 2 + self.offx.to(self.dtype) ** 2)
        self.spatial_term = -d2 / (2 * ss * ss)
        self.color_norm = 1.0 / (2 * config.sigma_color ** 2)
        self.image_rms = image_rms(ref, self.ref_mask)
        sig = (config.mean_sigma or 0.0) * self.image_rms
        self.mean_norm = 1.0 / (2 * self.C * sig * sig) if sig > 0 else 0.0
        if config.depth_min is not None:
            self.dmin, self.dmax = float(config.depth_min), float(config.depth_max)
        else:
            self.dmin, self.dmax = depth_range_from_volume(Tr, config.working_volume_min, config.working_volume_max)
        self.cos_min_tri = math.cos(math.radians(config.min_triangulation_angle))
        self.cos_filter_tri = math.cos(math.radians(config.filter_min_triangulation_angle))
        if config.backend == "numba" and self.device.type != "cpu":
            raise LumimvsError(f"PatchMatch: backend 'numba' needs CPU tensors, the images are on {self.device}")
        self.use_numba = self.device.type == "cpu" and config.backend in ("auto", "numba")
        self._kernel_inputs = None

    @property
    def kernel_inputs(self):
        """The numpy arrays of the numba kernels (built on first use)."""
        if self._kernel_inputs is None:
            from lumimvs.mvs import kernels

            self._kernel_inputs = kernels.KernelInputs(self)
        return self._kernel_inputs

    def rays(self, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Rays ``K^-1 [x, y, 1]`` (z = 1) of integer or float pixels, shape ``y.shape + (3,)``."""
        p = torch.stack([x.to(self.dtype), y.to(self.dtype), torch.ones_like(x, dtype=self.dtype)], -1)
        return p @ self.Kinv.T


def image_rms(image: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """RMS over channels of the per-channel standard deviation of a ``(C, H, W)`` image (inside ``mask``)."""
    x = image.reshape(image.shape[0], -1).double()
    if mask is not None:
        x = x[:, mask.reshape(-1)]
    return float(x.var(dim=1, unbiased=False).mean().sqrt()) if x.shape[1] else 0.0


def _project(K: torch.Tensor, Y: torch.Tensor):
    z = Y[..., 2]
    zs = torch.where(z.abs() > 1e-12, z, torch.full_like(z, 1e-12))
    u = (K[0, 0] * Y[..., 0] + K[0, 1] * Y[..., 1]) / zs + K[0, 2]
    v = K[1, 1] * Y[..., 1] / zs + K[1, 2]
    return u, v, z


def ref_stats(ctx: _Context, y: torch.Tensor, x: torch.Tensor):
    """Reference-window statistics at pixels ``(y, x)``: normalised bilateral weights ``w (Q, N)``,
    weighted mean ``mr (C, Q, 1)``, ``wb = [w, w * (r - mr)]`` ``(C, Q, N, 2)``, the summed variance
    ``var_r (Q,)`` and the homogeneous window pixels ``pix (Q, N, 3)``. Window pixels outside the
    reference image get weight 0."""
    H, W = ctx.H, ctx.W
    qy = y[:, None] + ctx.offy[None]
    qx = x[:, None] + ctx.offx[None]
    inside = (qy >= 0) & (qy < H) & (qx >= 0) & (qx < W)
    rv = ctx.ref[:, qy.clamp(0, H - 1), qx.clamp(0, W - 1)]  # (C, Q, N)
    centre = ctx.ref[:, y, x]  # (C, Q)
    dcol2 = ((rv - centre[:, :, None]) ** 2).mean(0)
    # softmax = exp(...) normalised, computed relative to the largest term (no 0 / 0 when all underflow)
    logits = (ctx.spatial_term[None] - dcol2 * ctx.color_norm).masked_fill(~inside, float("-inf"))
    w = torch.softmax(logits, dim=1)
    mr = (w[None] * rv).sum(-1, keepdim=True)
    rc = rv - mr
    wrc = w[None] * rc
    var_r = (wrc * rc).sum(-1).sum(0)
    wb = torch.stack([w.expand(rc.shape[0], -1, -1), wrc], -1)
    pix = torch.stack([qx.to(ctx.dtype), qy.to(ctx.dtype), torch.ones_like(w)], -1)
    return w, mr, wb, var_r, pix


def source_costs(ctx: _Context, y: torch.Tensor, x: torch.Tensor, depth: torch.Tensor, normal: torch.Tensor,
                 with_details: bool = False, stats=None):
    """Per-source photometric costs ``(S, Q)`` of hypotheses at pixels ``(y, x)``.

    Invalid sources (see the module docstring) get ``MAX_COST``. With ``with_details`` also returns
    the cosine of the triangulation angle ``(S, Q)`` and the forward-backward error ``(S, Q)``
    (``inf`` without source depths or where undefined). ``stats``: ``ref_stats(ctx, y, x)`` if
    already computed (it only depends on the pixels). All sources are processed at once.
    """
    cfg = ctx.cfg
    H, W, dt = ctx.H, ctx.W, ctx.dtype
    w, mr, wb, var_r, pix = ref_stats(ctx, y, x) if stats is None else stats
    xf, yf = x.to(dt), y.to(dt)
    base = torch.stack([xf, yf, torch.ones_like(xf)], -1)  # (Q, 3)
    rp = base @ ctx.Kinv.T
    Xp = depth[:, None] * rp  # centre point, ref camera frame
    h = (normal * Xp).sum(-1)  # plane n.X = h (< 0 for a plane facing the camera)
    hs = torch.where(h.abs() > 1e-12, h, torch.full_like(h, -1e-12))
    # n . K^-1 [qx, qy, 1] is linear in the window offsets
    a = normal @ ctx.Kinv  # (Q, 3)
    offx, offy = ctx.offx.to(dt), ctx.offy.to(dt)
    den = (a * base).sum(-1)[:, None] + a[:, 0:1] * offx[None] + a[:, 1:2] * offy[None]  # (Q, N)
    okq = (den < -1e-12) & (h < 0)[:, None]  # the window ray meets the plane in front of the camera

    # centre validity per source: in front, inside the image (and mask), triangulation angle, facing
    R, t = ctx.R, ctx.t  # (S, 3, 3), (S, 3)
    Yp = torch.einsum("sij,qj->sqi", R, Xp) + t[:, None]
    up, vp, zp = _project(ctx.K, Yp)  # (S, Q)
    valid = (zp > 0) & (up >= 0) & (up <= W - 1) & (vp >= 0) & (vp <= H - 1)
    if ctx.src_masks is not None:
        ui = up.round().clamp(0, W - 1).long()
        vi = vp.round().clamp(0, H - 1).long()
        valid &= torch.stack([ctx.src_masks[s][vi[s], ui[s]] for s in range(ctx.S)])
    to_ref = -Xp  # (Q, 3)
    to_src = ctx.centers[:, None] - Xp[None]  # (S, Q, 3)
    cos_tri = (to_ref[None] * to_src).sum(-1) / (to_ref.norm(dim=-1)[None] * to_src.norm(dim=-1)).clamp_min(1e-12)
    valid &= cos_tri <= ctx.cos_min_tri
    valid &= ((normal[None] * to_src).sum(-1) > 0) & (h < 0)[None]  # plane faces the source and the reference

    # plane-induced homographies K (R + t n^T / h) K^-1, composed with the pixel -> grid_sample
    # normalisation (u' = 2 u / (W - 1) - 1), applied to the window pixels in one batched matmul
    M = R[:, None] + t[:, None, :, None] * (normal / hs[:, None])[None, :, None, :]  # (S, Q, 3, 3)
    Hm = ctx.K_grid @ M @ ctx.Kinv
    hq = torch.einsum("qnj,sqij->sqni", pix, Hm)  # (S, Q, N, 3)
    wq = hq[..., 2:3]
    front = wq > 1e-12
    grid = hq[..., :2] / wq
    if not (bool(okq.all()) and bool(front.all())):  # rare (grazing planes, points behind a source):
        grid = torch.where(okq[None, :, :, None] & front, grid, torch.full_like(wq, -3.0))  # sample outside
    sv = F.grid_sample(ctx.src_stack, grid, mode="bilinear", padding_mode="zeros", align_corners=True)  # (S, C, Q, N)
    # weighted NCC: the samples, shifted by the reference mean (float32 accuracy), laid out as
    # (C, Q, S, N) so that the weighted sums are batched matrix products with the window weights
    C, Q = sv.shape[1], sv.shape[2]
    buf = torch.empty((C, Q, ctx.S, sv.shape[3]), dtype=dt, device=ctx.device)
    torch.sub(sv.permute(1, 2, 0, 3), mr[:, :, None], out=buf)
    mc = buf @ wb  # (C, Q, S, 2): weighted mean and covariance term per channel
    e2 = (buf * buf) @ w[None, :, :, None]  # (C, Q, S, 1)
    ms = mc[..., 0]
    var_s = (e2[..., 0] - ms * ms).sum(0).T  # (S, Q)
    cov = mc[..., 1].sum(0).T
    okv = (var_r[None] >= cfg.min_variance) & (var_s >= cfg.min_variance)
    ncc = cov / torch.sqrt((var_r[None] * var_s).clamp_min(1e-30))
    c = 1 - ncc
    if ctx.mean_norm > 0:
        c = c + 1 - torch.exp(-(ms * ms).sum(0).T * ctx.mean_norm)
    costs = torch.where(valid & okv, c.clamp(0, MAX_COST), torch.full_like(ncc, MAX_COST))
    if not with_details:
        return costs
    if ctx.src_depths is not None:
        fb = torch.stack([_forward_backward(ctx, s, up[s], vp[s], valid[s], x, y) for s in range(ctx.S)])
    else:
        fb = torch.full_like(costs, float("inf"))
    return costs, cos_tri, fb


def _forward_backward(ctx: _Context, s: int, up, vp, valid, x, y) -> torch.Tensor:
    H, W = ctx.H, ctx.W
    ui = up.round().clamp(0, W - 1).long()
    vi = vp.round().clamp(0, H - 1).long()
    ds = ctx.src_depths[s][vi, ui]
    ok = valid & (ds > 0)
    Xs = ds[:, None] * ctx.rays(vp, up)  # source camera frame (shared K)
    Xr = (Xs - ctx.t[s][None]) @ ctx.R[s]  # R^T (Xs - t)
    ub, vb, zb = _project(ctx.K, Xr)
    err = torch.sqrt((ub - x.to(ctx.dtype)) ** 2 + (vb - y.to(ctx.dtype)) ** 2)
    ok &= zb > 0
    return torch.where(ok, err, torch.full_like(err, float("inf")))


def aggregate_costs(ctx: _Context, costs: torch.Tensor, fb: torch.Tensor | None,
                    selected: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Multi-view cost ``(Q,)`` of per-source ``costs (S, Q)``: the mean of the ``top_k_views``
    smallest, or with ``selected (k, Q)`` of those sources. Returns the cost and the sources used.

    Each per-source cost is clamped at ``cost_truncation``; in the geometric pass it then gets
    ``regularizer * min(fb, max_cost)``.
    """
    cfg = ctx.cfg
    if cfg.cost_truncation is not None:
        costs = costs.clamp(max=cfg.cost_truncation)
    if fb is not None:
        costs = costs + cfg.geom_consistency_regularizer * fb.clamp(max=cfg.geom_consistency_max_cost)
    if selected is None:
        k = min(cfg.top_k_views, costs.shape[0])
        best, selected = torch.sort(costs, dim=0, stable=True)  # ties: the lower source index, as the kernel
        best, selected = best[:k], selected[:k]
    else:
        best = costs.gather(0, selected)
    return best.mean(0), selected


def hypothesis_costs(ctx: _Context, y, x, depth, normal, active=None) -> torch.Tensor:
    """Multi-view costs ``(M, P)`` of ``M`` hypotheses per pixel (``depth (M, P)``, ``normal (M, P, 3)``;
    ``(P,)`` / ``(P, 3)`` for one), in pixel chunks of ``chunk_size`` sharing the reference statistics.

    ``active (M, P)`` (optional): only these entries are needed; the numba backend skips the others
    (their value is then ``inf``), the torch backend computes everything. With ``view_selection =
    "pixel"`` hypothesis 0 is the pixel's current one and its k best sources serve every hypothesis."""
    if ctx.use_numba:
        from lumimvs.mvs import kernels

        return kernels.hypothesis_costs(ctx.kernel_inputs, y, x, depth, normal, active)
    single = depth.dim() == 1
    if single:
        depth, normal = depth[None], normal[None]
    M, P = depth.shape
    out = torch.empty((M, P), dtype=ctx.dtype, device=ctx.device)
    n = max(1, ctx.cfg.chunk_size)
    geometric = ctx.src_depths is not None
    for i in range(0, P, n):
        sl = slice(i, i + n)
        stats = ref_stats(ctx, y[sl], x[sl])
        selected = None
        for m in range(M):
            if geometric:
                c, _, fb = source_costs(ctx, y[sl], x[sl], depth[m, sl], normal[m, sl], True, stats)
            else:
                c, fb = source_costs(ctx, y[sl], x[sl], depth[m, sl], normal[m, sl], False, stats), None
            out[m, sl], sel = aggregate_costs(ctx, c, fb, selected)
            if ctx.cfg.view_selection == "pixel":
                selected = sel
    return out[0] if single else out


# ----------------------------------------------------------------------------------- steps
_SKIP_UNCHANGED = True
"""Propagation tries only the neighbours whose plane changed in their last half-pass (the results
are the same; the tests compare both)."""


def checkerboard_pixels(ctx: _Context, color: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(y, x)`` of the pixels of one checkerboard colour (``(x + y) % 2 == color``) inside the mask."""
    yy, xx = torch.meshgrid(torch.arange(ctx.H, device=ctx.device), torch.arange(ctx.W, device=ctx.device),
                            indexing="ij")
    sel = ((yy + xx) % 2) == color
    if ctx.ref_mask is not None:
        sel &= ctx.ref_mask
    return yy[sel], xx[sel]


def propagation_neighbours(distances: Sequence[int]) -> list[tuple[int, int]]:
    """(dy, dx) of the propagation neighbours: up, down, left, right at each distance."""
    out = []
    for d in distances:
        out += [(-d, 0), (d, 0), (0, -d), (0, d)]
    return out


def propagate_step(ctx: _Context, depth, normal, cost, color: int, changed: torch.Tensor | None = None) -> None:
    """One propagation half-pass, in place: pixels of ``color`` try their neighbours' planes.

    ``changed`` (optional ``(H, W)`` bool): the neighbours whose plane changed in their last
    half-pass; only those are tried. From the second iteration on this changes nothing: a pixel
    tried an unchanged neighbour's plane in its previous half-pass, and its cost can only have
    fallen since.
    """
    y, x = checkerboard_pixels(ctx, color)
    if y.numel() == 0:
        return
    rp = ctx.rays(y, x)
    cand_d, cand_n, cand_ok = [], [], []
    for dy, dx in propagation_neighbours(ctx.cfg.propagation_distances):
        ny, nx = y + dy, x + dx
        ok = (ny >= 0) & (ny < ctx.H) & (nx >= 0) & (nx < ctx.W)
        nyc, nxc = ny.clamp(0, ctx.H - 1), nx.clamp(0, ctx.W - 1)
        dq = depth[nyc, nxc]
        nq = normal[:, nyc, nxc].T
        ok &= dq > 0
        Xq = dq[:, None] * ctx.rays(nyc, nxc)
        den = (nq * rp).sum(-1)
        dp = (nq * Xq).sum(-1) / torch.where(den < -1e-12, den, torch.full_like(den, -1.0))
        ok &= (den < -1e-12) & (dp >= ctx.dmin) & (dp <= ctx.dmax)
        if changed is not None:
            ok &= changed[nyc, nxc]
        cand_d.append(torch.where(ok, dp, torch.full_like(dp, 0.5 * (ctx.dmin + ctx.dmax))))
        cand_n.append(torch.where(ok[:, None], nq, -rp / rp.norm(dim=-1, keepdim=True)))
        cand_ok.append(ok)
    _select(ctx, y, x, depth, normal, cost, cand_d, cand_n, cand_ok)


def _select(ctx, y, x, depth, normal, cost, cand_d, cand_n, cand_ok) -> None:
    bd, bn = depth[y, x].clone(), normal[:, y, x].T.clone()
    shared = ctx.cfg.view_selection == "pixel"
    if shared:  # the current hypothesis first: its sources serve all, and its cost is re-taken on them
        cand_d, cand_n, cand_ok = [bd, *cand_d], [bn, *cand_n], [torch.ones_like(cand_ok[0]), *cand_ok]
    M = len(cand_d)
    d = torch.stack(cand_d)  # (M, P)
    n = torch.stack(cand_n)  # (M, P, 3)
    ok = torch.stack(cand_ok)
    c = hypothesis_costs(ctx, y, x, d, n, ok)
    c = torch.where(ok, c, torch.full_like(c, float("inf")))
    best = c[0].clone() if shared else cost[y, x].clone()
    for m in range(int(shared), M):  # sequential strict-less keeps the first best (same rule as the reference)
        better = c[m] < best
        best = torch.where(better, c[m], best)
        bd = torch.where(better, d[m], bd)
        bn = torch.where(better[:, None], n[m], bn)
    cost[y, x] = best
    depth[y, x] = bd
    normal[:, y, x] = bn.T


def _random_normals(ctx, rp, gen) -> torch.Tensor:
    n = torch.randn(rp.shape, generator=gen, device=ctx.device, dtype=ctx.dtype)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    flip = (n * rp).sum(-1) > 0
    return torch.where(flip[:, None], -n, n)


def refine_step(ctx: _Context, depth, normal, cost, color: int, scale: float, gen) -> None:
    """Random refinement half-pass, in place: random, perturbed (depth+normal), perturbed normal, perturbed depth."""
    y, x = checkerboard_pixels(ctx, color)
    if y.numel() == 0:
        return
    cfg = ctx.cfg
    rp = ctx.rays(y, x)
    d0, n0 = depth[y, x], normal[:, y, x].T
    P = y.numel()
    rnd_d = ctx.dmin + (ctx.dmax - ctx.dmin) * torch.rand(P, generator=gen, device=ctx.device, dtype=ctx.dtype)
    rnd_n = _random_normals(ctx, rp, gen)
    step = cfg.depth_perturbation * scale * (ctx.dmax - ctx.dmin)
    pd = d0 + step * (2 * torch.rand(P, generator=gen, device=ctx.device, dtype=ctx.dtype) - 1)
    pd = pd.clamp(ctx.dmin, ctx.dmax)
    pn = n0 + cfg.normal_perturbation * scale * torch.randn(n0.shape, generator=gen, device=ctx.device, dtype=ctx.dtype)
    pn = pn / pn.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    pn = torch.where(((pn * rp).sum(-1) < 0)[:, None], pn, n0)
    ones = torch.ones(P, dtype=torch.bool, device=ctx.device)
    _select(ctx, y, x, depth, normal, cost, [rnd_d, pd, d0, pd], [rnd_n, pn, pn, n0], [ones] * 4)


def random_init(ctx: _Context, gen):
    H, W = ctx.H, ctx.W
    yy, xx = torch.meshgrid(torch.arange(H, device=ctx.device), torch.arange(W, device=ctx.device), indexing="ij")
    y, x = yy.reshape(-1), xx.reshape(-1)
    depth = ctx.dmin + (ctx.dmax - ctx.dmin) * torch.rand(H * W, generator=gen, device=ctx.device, dtype=ctx.dtype)
    normal = _random_normals(ctx, ctx.rays(y, x), gen)
    return depth.reshape(H, W), normal.T.reshape(3, H, W).contiguous()


def evaluate_maps(ctx: _Context, depth, normal) -> torch.Tensor:
    """Multi-view cost of every pixel's hypothesis (MAX_COST... where depth <= 0 or outside the mask)."""
    cost = torch.full((ctx.H, ctx.W), float(MAX_COST) * 10, dtype=ctx.dtype, device=ctx.device)
    sel = depth > 0
    if ctx.ref_mask is not None:
        sel &= ctx.ref_mask
    y, x = torch.nonzero(sel, as_tuple=True)
    cost[y, x] = hypothesis_costs(ctx, y, x, depth[y, x], normal[:, y, x].T)
    return cost


def filter_maps(ctx: _Context, depth, normal) -> torch.Tensor:
    """Boolean (H, W) map of pixels with at least ``filter_min_num_consistent`` consistent sources."""
    cfg = ctx.cfg
    keep = torch.zeros((ctx.H, ctx.W), dtype=torch.bool, device=ctx.device)
    sel = depth > 0
    if ctx.ref_mask is not None:
        sel &= ctx.ref_mask
    y, x = torch.nonzero(sel, as_tuple=True)
    n = max(1, y.numel() if ctx.use_numba else cfg.chunk_size)
    for i in range(0, y.numel(), n):
        yy, xx = y[i:i + n], x[i:i + n]
        if ctx.use_numba:
            from lumimvs.mvs import kernels

            c, ct, fb = kernels.source_costs_details(ctx.kernel_inputs, yy, xx, depth[yy, xx], normal[:, yy, xx].T)
        else:
            c, ct, fb = source_costs(ctx, yy, xx, depth[yy, xx], normal[:, yy, xx].T, with_details=True)
        ok = (c <= 1 - cfg.filter_min_ncc) & (ct <= ctx.cos_filter_tri)
        if ctx.src_depths is not None:
            ok &= fb <= cfg.filter_geom_consistency_max_cost
        keep[yy, xx] = ok.sum(0) >= cfg.filter_min_num_consistent
    return keep


# ----------------------------------------------------------------------------------- drivers
def _check_inputs(images, K, cams_from_object, masks, indices):
    if len(images) == 0:
        raise LumimvsError("PatchMatch: no images")
    shapes = {tuple(im.shape) for im in images}
    for i, im in enumerate(images):
        if not isinstance(im, torch.Tensor) or im.dim() != 3:
            raise LumimvsError(f"PatchMatch: image {i} must be a (C, H, W) tensor, got "
                               f"{type(im).__name__} {tuple(getattr(im, 'shape', ()))}")
    if len(shapes) != 1:
        raise LumimvsError(f"PatchMatch: images (feature maps) differ in size: {sorted(shapes)}; "
                           "all views need the same (C, H, W)")
    if len(cams_from_object) != len(images):
        raise LumimvsError(f"PatchMatch: {len(images)} images but {len(cams_from_object)} cameras "
                           "(cams_from_object); every view needs a camera")
    for i, T in enumerate(cams_from_object):
        if T is None or np.asarray(T).shape != (4, 4):
            raise LumimvsError(f"PatchMatch: camera of view {i} missing or not a (4, 4) cam_from_object")
    if np.asarray(K).shape != (3, 3):
        raise LumimvsError(f"PatchMatch: K must be (3, 3), got {np.asarray(K).shape}")
    for i in indices:
        if not 0 <= i < len(images):
            raise LumimvsError(f"PatchMatch: view index {i} out of range (0..{len(images) - 1})")
    if masks is not None:
        if len(masks) != len(images):
            raise LumimvsError(f"PatchMatch: {len(images)} images but {len(masks)} masks")
        _, H, W = images[0].shape
        for i, m in enumerate(masks):
            if tuple(m.shape) != (H, W):
                raise LumimvsError(f"PatchMatch: mask {i} has shape {tuple(m.shape)}, expected {(H, W)}")


def run_patchmatch(images: Sequence[torch.Tensor], K, cams_from_object: Sequence[np.ndarray], ref_index: int,
                   source_indices: Sequence[int] | None = None, config: PatchMatchConfig | None = None,
                   masks: Sequence[torch.Tensor] | None = None, init: tuple | None = None,
                   source_depths: Sequence[torch.Tensor] | None = None, apply_filter: bool | None = None
                   ) -> PatchMatchResult:
    """PatchMatch for one reference view.

    Args:
        images: per view a ``(C, H, W)`` float tensor (all the same size, dtype and device).
        K: ``(3, 3)`` intrinsics shared by all views (pixel centres at integer coordinates).
        cams_from_object: per view the ``(4, 4)`` object -> camera transform.
        ref_index: the reference view.
        source_indices: source views; None: ``select_source_views`` with ``config.num_source_views``.
        config: options (defaults: ``PatchMatchConfig()``).
        masks: optional per view ``(H, W)`` bool masks; reference pixels outside get depth 0, source
            projections outside count as invalid.
        init: optional ``(depth (H, W), normal (3, H, W))`` start instead of the random one (pixels with
            depth <= 0 are initialised randomly).
        source_depths: per view depth maps (indexed like ``images``; only the sources are read): if
            given, this is the geometric-consistency pass.
        apply_filter: filter the result; None: ``config.filter``.

    Returns:
        ``PatchMatchResult(depth (H, W), normal (3, H, W), cost (H, W))`` on the images' device.
    """
    config = config or PatchMatchConfig()
    if source_indices is None:
        source_indices = select_source_views(cams_from_object, ref_index, config.num_source_views,
                                             config.min_triangulation_angle)
    source_indices = list(source_indices)
    _check_inputs(images, K, cams_from_object, masks, [ref_index, *source_indices])
    if not source_indices:
        raise LumimvsError(f"PatchMatch: view {ref_index} has no source views")
    if ref_index in source_indices:
        raise LumimvsError(f"PatchMatch: the reference view {ref_index} is among its source views")
    if masks is not None and not bool(masks[ref_index].bool().any()):
        raise LumimvsError(f"PatchMatch: the mask of view {ref_index} is empty (no pixel to reconstruct)")
    if source_depths is not None:
        for s in source_indices:
            if source_depths[s] is None or tuple(source_depths[s].shape) != tuple(images[0].shape[1:]):
                raise LumimvsError(f"PatchMatch: geometric pass needs a depth map of source view {s} "
                                   f"of shape {tuple(images[0].shape[1:])}")
    with torch.no_grad():
        ctx = _Context(images, K, cams_from_object, ref_index, source_indices, config, masks, source_depths)
        gen = torch.Generator(device=ctx.device)
        gen.manual_seed(int(config.seed) * 1000003 + int(ref_index))
        depth, normal = random_init(ctx, gen)
        if init is not None:
            d0 = torch.as_tensor(init[0]).to(ctx.device, ctx.dtype)
            n0 = torch.as_tensor(init[1]).to(ctx.device, ctx.dtype)
            good = (d0 > 0) & (d0 >= ctx.dmin) & (d0 <= ctx.dmax)
            depth = torch.where(good, d0, depth)
            normal = torch.where(good[None], n0, normal)
        if ctx.ref_mask is not None:  # pixels outside the mask carry no hypothesis (and propagate none)
            depth = torch.where(ctx.ref_mask, depth, torch.zeros_like(depth))
        cost = evaluate_maps(ctx, depth, normal)
        n_iter = config.num_iterations
        if source_depths is not None and config.geom_num_iterations is not None:
            n_iter = config.geom_num_iterations
        changed = torch.ones((ctx.H, ctx.W), dtype=torch.bool, device=ctx.device)
        for it in range(n_iter):
            scale = 0.5 ** it
            for color in (0, 1):
                y, x = checkerboard_pixels(ctx, color)
                d_before, n_before = depth[y, x].clone(), normal[:, y, x].clone()
                # (in the first iteration no pixel has tried its neighbours' planes yet)
                propagate_step(ctx, depth, normal, cost, color, changed if _SKIP_UNCHANGED and it > 0 else None)
                refine_step(ctx, depth, normal, cost, color, scale, gen)
                changed[y, x] = (depth[y, x] != d_before) | (normal[:, y, x] != n_before).any(0)
        valid = torch.ones_like(depth, dtype=torch.bool)
        if ctx.ref_mask is not None:
            valid &= ctx.ref_mask
        if config.filter if apply_filter is None else apply_filter:
            valid &= filter_maps(ctx, depth, normal)
        depth = torch.where(valid, depth, torch.zeros_like(depth))
        normal = torch.where(valid[None], normal, torch.zeros_like(normal))
        cost = torch.where(valid, cost.clamp(max=MAX_COST + config.geom_consistency_regularizer
                                             * config.geom_consistency_max_cost), torch.full_like(cost, MAX_COST))
    return PatchMatchResult(depth, normal, cost)


def run_patchmatch_all(images: Sequence[torch.Tensor], K, cams_from_object: Sequence[np.ndarray],
                       config: PatchMatchConfig | None = None, masks: Sequence[torch.Tensor] | None = None,
                       views: Sequence[int] | None = None, progress: bool = False) -> dict[int, PatchMatchResult]:
    """Photometric pass over ``views`` (default all), then (``geom_consistency``) the geometric pass.

    Source views are chosen by ``select_source_views`` among all views; the geometric pass of a
    view reads the photometric depth maps of its sources (which are computed as needed).
    Returns ``{view: PatchMatchResult}`` (filtered per ``config.filter``).
    """
    config = config or PatchMatchConfig()
    views = list(range(len(images))) if views is None else list(views)
    _check_inputs(images, K, cams_from_object, masks, views)
    sources = {v: select_source_views(cams_from_object, v, config.num_source_views, config.min_triangulation_angle)
               for v in views}
    need = sorted(set(views) | ({s for v in views for s in sources[v]} if config.geom_consistency else set()))
    bar = _progress(len(need) + (len(views) if config.geom_consistency else 0), progress)
    photo: dict[int, PatchMatchResult] = {}
    for v in need:
        src = sources.get(v) or select_source_views(cams_from_object, v, config.num_source_views,
                                                    config.min_triangulation_angle)
        photo[v] = run_patchmatch(images, K, cams_from_object, v, src, config, masks,
                                  apply_filter=config.filter and not config.geom_consistency)
        bar.update(1)
    if not config.geom_consistency:
        bar.close()
        return {v: photo[v] for v in views}
    depths = [photo[i].depth if i in photo else None for i in range(len(images))]
    out = {}
    for v in views:
        out[v] = run_patchmatch(images, K, cams_from_object, v, sources[v], config, masks,
                                init=(photo[v].depth, photo[v].normal), source_depths=depths)
        bar.update(1)
    bar.close()
    return out


def _progress(total: int, enabled: bool):
    if enabled:
        from tqdm import tqdm

        return tqdm(total=total, desc="patchmatch", unit="pass")

    class _Null:
        def update(self, n):
            pass

        def close(self):
            pass

    return _Null()
