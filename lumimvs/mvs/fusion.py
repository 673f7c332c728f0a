"""COLMAP-like fusion of depth and normal maps into a point cloud (object frame).

Algorithm (after COLMAP's ``StereoFusion``): views are visited in order, pixels row-major. An
unfused pixel with a depth starts a cluster and is its *reference*; a breadth-first traversal
(up to ``max_traversal_depth`` levels) projects every accepted member into the other views that
overlap its view (the ``check_num_images`` views nearest by optical-axis angle) and visits the pixel
it falls on. A visited pixel joins the cluster when, compared with the reference point and normal,
its depth differs by at most ``max_depth_error`` (relative, the reference projected into that view),
the reference reprojects within ``max_reproj_error`` pixels of it, and the normals differ by at
most ``max_normal_error`` degrees. A pixel joins at most one cluster. A cluster with at least
``min_num_pixels`` members (at most ``max_num_pixels`` are collected) becomes a point: the median
position (``position``: mean by default, median as COLMAP) and colour, the normalised mean normal,
and the number of distinct views.

Differences from COLMAP: the position is the mean (COLMAP's median is ``position="median"``);
the views are visited in index order (COLMAP uses its own order); overlapping views come from the camera geometry (COLMAP uses the shared
sparse points); there is no mask/bounding-box option here (pass masked depth maps instead).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lumimvs.errors import LumimvsError
from lumimvs.mvs.patchmatch import select_source_views


@dataclass
class FusionConfig:
    """Fusion options (COLMAP's ``StereoFusionOptions`` names and defaults)."""

    min_num_pixels: int = 5
    """Minimum number of fused pixels for a point (COLMAP 5)."""
    max_num_pixels: int = 10000
    """Maximum number of pixels fused into one point (COLMAP 10000)."""
    max_traversal_depth: int = 100
    """Maximum depth of the breadth-first traversal (COLMAP 100)."""
    max_reproj_error: float = 2.0
    """Pixels (COLMAP 2)."""
    max_depth_error: float = 0.01
    """Relative depth error (COLMAP 0.01)."""
    max_normal_error: float = 10.0
    """Degrees (COLMAP 10)."""
    check_num_images: int = 50
    """Number of overlapping views checked per view (COLMAP 50)."""
    position: str = "mean"
    """How a cluster's position is estimated: ``"mean"`` (lumimvs default) or ``"median"``
    (component-wise, as COLMAP). The mean of points on a plane lies on it; the component-wise
    median of points on a tilted plane does not (0.15 px off on the tests' plane)."""

    def __post_init__(self):
        if self.position not in ("mean", "median"):
            raise LumimvsError(f"FusionConfig.position must be 'mean' or 'median', got {self.position!r}")


@dataclass
class FusedPoints:
    """A fused point cloud in the object frame."""

    xyz: np.ndarray  # (N, 3) float64, mm
    normal: np.ndarray  # (N, 3) unit
    color: np.ndarray  # (N, 3) uint8
    views: np.ndarray  # (N,) number of distinct views that support the point

    def __len__(self) -> int:
        return len(self.xyz)


def _np(a):
    try:
        import torch

        if isinstance(a, torch.Tensor):
            return a.detach().cpu().numpy()
    except ImportError:  # pragma: no cover
        pass
    return np.asarray(a)


def fuse(depths: Sequence, normals: Sequence, K, cams_from_object: Sequence[np.ndarray],
         colors: Sequence | None = None, config: FusionConfig | None = None) -> FusedPoints:
    """Fuse per-view ``depth (H, W)`` (camera z, 0 = none) and ``normal (3, H, W)`` (camera frame) maps.

    ``colors``: optional per view ``(H, W, 3)`` uint8 or float in [0, 1]; grey otherwise.
    """
    cfg = config or FusionConfig()
    n = len(depths)
    if n == 0:
        raise LumimvsError("fusion: no depth maps")
    if len(normals) != n or len(cams_from_object) != n or (colors is not None and len(colors) != n):
        raise LumimvsError(f"fusion: {n} depth maps but {len(normals)} normal maps, {len(cams_from_object)} "
                           f"cameras{'' if colors is None else f', {len(colors)} colour images'}")
    D = [_np(d).astype(np.float64) for d in depths]
    H, W = D[0].shape
    for i in range(n):
        if D[i].shape != (H, W):
            raise LumimvsError(f"fusion: depth map {i} has shape {D[i].shape}, expected {(H, W)}")
    Nm = [_np(m).astype(np.float64) for m in normals]
    for i in range(n):
        if Nm[i].shape != (3, H, W):
            raise LumimvsError(f"fusion: normal map {i} has shape {Nm[i].shape}, expected {(3, H, W)}")
    if colors is None:
        cols = [np.full((H, W, 3), 128, np.uint8)] * n
    else:
        cols = []
        for i, c in enumerate(colors):
            c = _np(c)
            if c.shape[:2] != (H, W):
                raise LumimvsError(f"fusion: colour image {i} has shape {c.shape}, expected {(H, W)} x 3")
            if c.ndim == 2:
                c = np.repeat(c[..., None], 3, -1)
            c = c[..., :3]
            if c.dtype != np.uint8:
                c = np.clip(np.round(c * 255), 0, 255).astype(np.uint8)
            cols.append(c)
    K = np.asarray(K, np.float64)
    Kinv = np.linalg.inv(K)
    T = [np.asarray(t, np.float64) for t in cams_from_object]
    Rs = [t[:3, :3] for t in T]
    ts = [t[:3, 3] for t in T]
    R_all, t_all = np.stack(Rs), np.stack(ts)
    overlap = [np.array(select_source_views(T, i, cfg.check_num_images, 0.0), dtype=int) for i in range(n)]
    cos_max_normal = math.cos(math.radians(cfg.max_normal_error))
    fused = [np.zeros((H, W), bool) for _ in range(n)]

    # per view: object-frame point and normal of every pixel
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ Kinv.T  # z = 1
    P_obj, N_obj = [], []
    for i in range(n):
        Xc = rays * D[i][..., None]
        P_obj.append((Xc - ts[i]) @ Rs[i])  # R^T (Xc - t)
        N_obj.append(np.moveaxis(Nm[i], 0, -1) @ Rs[i])

    def project(j, X):
        Y = Rs[j] @ X + ts[j]
        if Y[2] <= 0:
            return None
        return K[0, 0] * Y[0] / Y[2] + K[0, 1] * Y[1] / Y[2] + K[0, 2], K[1, 1] * Y[1] / Y[2] + K[1, 2], Y[2]

    out_xyz, out_n, out_c, out_v = [], [], [], []
    for i0 in range(n):
        ys, xs = np.nonzero(D[i0] > 0)
        for r0, c0 in zip(ys.tolist(), xs.tolist()):
            if fused[i0][r0, c0]:
                continue
            ref_X = P_obj[i0][r0, c0]
            ref_n = N_obj[i0][r0, c0]
            members = []
            queue = deque([(i0, r0, c0, 0)])
            while queue and len(members) < cfg.max_num_pixels:
                j, r, c, level = queue.popleft()
                if fused[j][r, c]:
                    continue
                d = D[j][r, c]
                if d <= 0:
                    continue
                if level > 0:
                    p = project(j, ref_X)
                    if p is None:
                        continue
                    pu, pv, pz = p
                    if abs(pz - d) / d > cfg.max_depth_error:
                        continue
                    if (pu - c) ** 2 + (pv - r) ** 2 > cfg.max_reproj_error ** 2:
                        continue
                    if float(ref_n @ N_obj[j][r, c]) < cos_max_normal:
                        continue
                fused[j][r, c] = True
                members.append((j, r, c))
                if level + 1 >= cfg.max_traversal_depth:
                    continue
                ks = overlap[j]
                if len(ks) == 0:
                    continue
                Y = np.einsum("kij,j->ki", R_all[ks], P_obj[j][r, c]) + t_all[ks]
                z = Y[:, 2]
                front = z > 0
                zs = np.where(front, z, 1.0)
                cu = np.rint((K[0, 0] * Y[:, 0] + K[0, 1] * Y[:, 1]) / zs + K[0, 2])
                cv = np.rint(K[1, 1] * Y[:, 1] / zs + K[1, 2])
                ok = front & (cu >= 0) & (cu < W) & (cv >= 0) & (cv < H)
                for k, a, b in zip(ks[ok].tolist(), cv[ok].astype(int).tolist(), cu[ok].astype(int).tolist()):
                    if not fused[k][a, b] and D[k][a, b] > 0:
                        queue.append((k, a, b, level + 1))
            if len(members) >= cfg.min_num_pixels:
                pts = np.array([P_obj[j][r, c] for j, r, c in members])
                nrm = np.array([N_obj[j][r, c] for j, r, c in members]).mean(0)
                nrm /= max(np.linalg.norm(nrm), 1e-12)
                col = np.array([cols[j][r, c] for j, r, c in members])
                out_xyz.append(pts.mean(0) if cfg.position == "mean" else np.median(pts, axis=0))
                out_n.append(nrm)
                out_c.append(np.median(col, axis=0).round().astype(np.uint8))
                out_v.append(len({j for j, _, _ in members}))
    if not out_xyz:
        return FusedPoints(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.int32))
    return FusedPoints(np.array(out_xyz), np.array(out_n), np.array(out_c, np.uint8), np.array(out_v, np.int32))
