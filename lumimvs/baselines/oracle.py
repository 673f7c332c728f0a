"""The oracle: exactly view-invariant, textured "features" from a simulated capture's ground truth.

Each object pixel gets ``sin`` of its true object-frame coordinates (4 channels of different
directions and periods), the same in every view by construction and varying fast enough to be
matched. Run through the same PatchMatch and fusion, it measures what the matcher, the view
selection, occlusions and fusion allow on a scene, so that a shortfall of the learned features
can be told apart from one of the stereo: ``lumimvs reconstruct CAP --method oracle``.
"""

from __future__ import annotations

import numpy as np

from lumimvs.capture.format import Capture
from lumimvs.errors import FormatError
from lumimvs.mvs.geometry import cams_from_object

PERIOD_MM = 4.0
"""Length over which the oracle's first three channels change by 1 radian (6.3 pixels at the demo's 0.64 mm)."""


def object_points(capture: Capture, view: int) -> tuple[np.ndarray, np.ndarray]:
    """``(points (H, W, 3), mask (H, W))``: the true object-frame point of every pixel of ``view``."""
    gt = capture.root / "gt" / "views" / f"{view:02d}"
    for f in ("depth.npy", "mask.npy"):
        if not (gt / f).is_file():
            raise FormatError(gt / f, None, "no such file (the oracle needs a simulated capture's ground truth)")
    depth, mask = np.load(gt / "depth.npy"), np.load(gt / "mask.npy")
    H, W = depth.shape
    yy, xx = np.mgrid[0:H, 0:W]
    rays = np.stack([xx, yy, np.ones_like(xx)], -1).reshape(-1, 3) @ np.linalg.inv(capture.rig.camera.K).T
    X = rays * depth.reshape(-1, 1)                                        # camera frame
    object_from_cam = np.linalg.inv(cams_from_object(capture)[view])
    P = X @ object_from_cam[:3, :3].T + object_from_cam[:3, 3]
    return P.reshape(H, W, 3), mask


def oracle_image(capture: Capture, view: int, period_mm: float = PERIOD_MM) -> np.ndarray:
    """``(H, W, 4)`` float32: ``sin`` of the true object coordinates (0 off the object)."""
    P, mask = object_points(capture, view)
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    img = np.stack([np.sin(x / period_mm), np.sin(y / period_mm), np.sin(z / period_mm),
                    np.sin((x - y + z) / (1.3 * period_mm))], -1).astype(np.float32)
    img[~mask] = 0
    return img
