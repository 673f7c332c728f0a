"""What PatchMatch needs of one reference view, as tensors on the images' device: the images and
masks, intrinsics and relative poses of the sources, the window and its bilateral terms, the
depth range, and the cost backend chosen for the device."""

from __future__ import annotations

import math

import numpy as np
import torch

from lumimvs.mvs.backends import select_backend
from lumimvs.mvs.config import PatchMatchConfig
from lumimvs.mvs.geometry import depth_range_from_volume, relative_pose


def window_offsets(radius: int, step: int) -> list[tuple[int, int]]:
    """(dy, dx) offsets of the matching window, row-major."""
    r = range(-radius, radius + 1, step)
    return [(dy, dx) for dy in r for dx in r]


class PatchContext:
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
        self.backend = select_backend(config.backend, self.device)(self)
        """The cost backend (``lumimvs.mvs.backends``), chosen once per reference view."""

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


def project(K: torch.Tensor, Y: torch.Tensor):
    """Pixel ``(u, v)`` and depth ``z`` of camera-frame points ``Y (..., 3)`` (``z`` near 0 kept finite)."""
    z = Y[..., 2]
    zs = torch.where(z.abs() > 1e-12, z, torch.full_like(z, 1e-12))
    u = (K[0, 0] * Y[..., 0] + K[0, 1] * Y[..., 1]) / zs + K[0, 2]
    v = K[1, 1] * Y[..., 1] / zs + K[1, 2]
    return u, v, z
