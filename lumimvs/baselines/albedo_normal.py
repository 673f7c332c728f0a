"""The albedo-normal baseline (Kang et al. 2019 style): per-pixel diffuse albedo and normal by
photometric stereo from the six face photos, used as a 6-channel feature image for the MVS.

Normals are expressed in the object frame so that a point has the same normal in every view.
The light vectors are evaluated at the pixel's ray point nearest the turntable axis (its depth is
unknown before MVS; the box is large, so the lighting changes slowly with depth).
"""

from __future__ import annotations

import numpy as np

from lumimvs.baselines.photometric_stereo import solve_albedo_normal
from lumimvs.capture.format import Capture
from lumimvs.rig.turntable import rotation_z


def nominal_points(capture: Capture, pixels: np.ndarray) -> np.ndarray:
    """World points ``(P, 3)`` on each pixel's ray, closest to the turntable axis."""
    o, d = capture.rig.camera.pixel_rays(pixels.astype(np.float64))
    # closest point of the ray o + t d to the z axis: minimise |(o + t d)_xy|
    dxy = d[:, :2]
    t = -np.sum(o[None, :2] * dxy, axis=1) / np.maximum(np.sum(dxy * dxy, axis=1), 1e-12)
    return o + t[:, None] * d


def albedo_normal_image(capture: Capture, view: int, mask: np.ndarray) -> np.ndarray:
    """``(H, W, C + 3)`` float32: albedo (C channels) then object-frame normal, zero off ``mask``."""
    b = capture.photos(view, "faces")                            # (6, H, W, C)
    H, W = mask.shape
    vv, uu = np.nonzero(mask)
    pix = np.stack([uu, vv], axis=1)
    rho, n_world = solve_albedo_normal(capture.rig, np.moveaxis(b[:, vv, uu], 0, 1), nominal_points(capture, pix))
    n_obj = n_world @ rotation_z(capture.theta(view))             # R^T n for row vectors
    out = np.zeros((H, W, rho.shape[1] + 3), np.float32)
    out[vv, uu] = np.concatenate([rho, n_obj], axis=1)
    return out
