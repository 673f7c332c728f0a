"""View geometry of a turntable capture: object -> camera transforms, relative poses, the depth
range of the working volume in a view, and the choice of source views. Shared by PatchMatch,
fusion and the baselines, without the matching code."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from lumimvs.errors import LumimvsError
from lumimvs.rig.turntable import rotation_z


def cams_from_object(capture) -> list[np.ndarray]:
    """Per capture view the ``(4, 4)`` object -> camera transform (the turntable turns the object)."""
    out = []
    for v in range(capture.num_views):
        T = np.eye(4)
        T[:3, :3] = rotation_z(capture.theta(v))
        out.append(capture.rig.camera.cam_from_world @ T)
    return out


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
