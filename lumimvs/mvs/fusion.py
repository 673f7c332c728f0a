"""COLMAP's fusion of depth and normal maps into a point cloud (object frame).

The algorithm of COLMAP's ``StereoFusion`` (``src/colmap/mvs/fusion.cc``), step by step:

* Views are fused one after another, starting with view 0; the next view is the first of the
  previous view's overlapping views (see below) that is not fused yet, else the first unfused view
  by index. Within a view, pixels are visited row-major.
* An unfused pixel with a depth starts a cluster and becomes its *reference* (point and normal).
  A depth-first traversal (a stack) projects every accepted member into each overlapping view that
  is not fused yet and pushes the pixel it falls on (rounded half away from zero). A popped pixel
  joins when it is unfused, has a depth, and -- unless it is the reference -- the reference point
  projected into its view has a relative depth error <= ``max_depth_error`` and a reprojection
  error <= ``max_reproj_error`` pixels, and its normal is within ``max_normal_error`` degrees of
  the reference normal. The traversal stops at ``max_traversal_depth`` levels or
  ``max_num_pixels`` members.
* A cluster of at least ``min_num_pixels`` members becomes a point: the component-wise median of
  the members' positions, normals (then normalised) and colours (COLMAP), or their mean
  (``statistic = "mean"``, the lumimvs default, see ``FusionConfig.statistic``); plus the number
  of distinct views among the members.

Differences from COLMAP: the defaults of ``max_reproj_error`` and ``min_num_pixels`` (see
``FusionConfig``); the overlapping views of a view are the ``check_num_images`` views nearest
by optical-axis angle (COLMAP ranks them by the number of shared sparse points, which a lightstage
capture does not have; pass ``overlap`` to give your own ranking); there is no mask or bounding-box
option (mask the depth maps instead); the position statistic defaults to the mean.

``fuse`` runs a numba kernel; ``fuse_reference`` is the same algorithm in plain Python (slow, for
the tests).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from lumimvs.errors import LumimvsError
from lumimvs.mvs.geometry import select_source_views


@dataclass
class FusionConfig:
    """Fusion options (COLMAP's ``StereoFusionOptions`` names and defaults)."""

    min_num_pixels: int = 3
    """Minimum number of fused pixels for a point (lumimvs 3, COLMAP 5; see ``max_reproj_error``)."""
    max_num_pixels: int = 10000
    """Maximum number of pixels fused into one point (COLMAP 10000)."""
    max_traversal_depth: int = 100
    """Maximum depth of the depth-first traversal (COLMAP 100)."""
    max_reproj_error: float = 0.5
    """Pixels (lumimvs 0.5, COLMAP 2). A cluster takes the pixels within this radius of the reference
    projection in every view, so the fused cloud is about that much sparser than a depth map; COLMAP's
    2 px suits full-resolution photos, 0.5 px the demo's 512 x 375 (docs/results.md, "Fusion density,
    and lumimvs' fusion defaults")."""
    max_depth_error: float = 0.01
    """Relative depth error (COLMAP 0.01)."""
    max_normal_error: float = 10.0
    """Degrees (COLMAP 10)."""
    check_num_images: int = 50
    """Number of overlapping views checked per view (COLMAP 50)."""
    statistic: str = "mean"
    """How a cluster's position, normal and colour are estimated: ``"median"`` (component-wise, as
    COLMAP) or ``"mean"`` (lumimvs default): the mean of points on a plane lies on it, the
    component-wise median of points on a tilted plane does not (0.15 px off on the tests' plane)."""

    def __post_init__(self):
        if self.statistic not in ("mean", "median"):
            raise LumimvsError(f"FusionConfig.statistic must be 'mean' or 'median', got {self.statistic!r}")
        if self.min_num_pixels < 1 or self.max_num_pixels < self.min_num_pixels:
            raise LumimvsError("FusionConfig: need 1 <= min_num_pixels <= max_num_pixels")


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


class _Inputs:
    """Checked inputs: per view object-frame points ``P (n, H, W, 3)``, normals ``N``, colours, cameras."""

    def __init__(self, depths, normals, K, cams_from_object, colors, cfg: FusionConfig, overlap):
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
        cols = []
        for i in range(n):
            c = np.full((H, W, 3), 128, np.uint8) if colors is None else _np(colors[i])
            if c.shape[:2] != (H, W):
                raise LumimvsError(f"fusion: colour image {i} has shape {c.shape}, expected {(H, W)} x 3")
            if c.ndim == 2:
                c = np.repeat(c[..., None], 3, -1)
            c = c[..., :3]
            if c.dtype != np.uint8:
                c = np.clip(np.round(c * 255), 0, 255).astype(np.uint8)
            cols.append(c)
        self.K = np.asarray(K, np.float64)
        T = [np.asarray(t, np.float64) for t in cams_from_object]
        for i, t in enumerate(T):
            if t.shape != (4, 4):
                raise LumimvsError(f"fusion: camera {i} must be a (4, 4) cam_from_object, got {t.shape}")
        self.R = np.stack([t[:3, :3] for t in T])
        self.t = np.stack([t[:3, 3] for t in T])
        if overlap is None:
            overlap = [select_source_views(T, i, cfg.check_num_images, 0.0) for i in range(n)]
        if len(overlap) != n:
            raise LumimvsError(f"fusion: {n} views but {len(overlap)} overlap lists")
        L = max(1, max(len(o) for o in overlap))
        self.overlap = np.full((n, L), -1, np.int64)
        for i, o in enumerate(overlap):
            o = [int(k) for k in o][: cfg.check_num_images]
            if any(not 0 <= k < n or k == i for k in o):
                raise LumimvsError(f"fusion: overlap list of view {i} names an invalid view: {o}")
            self.overlap[i, :len(o)] = o
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(self.K).T  # z = 1
        self.D = np.ascontiguousarray(np.stack(D))
        # object frame: X = R^T (Xc - t), n = R^T n_c
        self.P = np.ascontiguousarray(np.stack([(rays * D[i][..., None] - self.t[i]) @ self.R[i] for i in range(n)]))
        self.N = np.ascontiguousarray(np.stack([np.moveaxis(Nm[i], 0, -1) @ self.R[i] for i in range(n)]))
        self.C = np.ascontiguousarray(np.stack(cols))
        self.n, self.H, self.W = n, H, W


def _round_away(x: float) -> float:
    """``std::round``: half away from zero."""
    return math.copysign(math.floor(abs(x) + 0.5), x)


def fuse_reference(depths: Sequence, normals: Sequence, K, cams_from_object: Sequence[np.ndarray],
                   colors: Sequence | None = None, config: FusionConfig | None = None,
                   overlap: Sequence[Sequence[int]] | None = None) -> FusedPoints:
    """:func:`fuse` in plain Python: slow and obvious, for the tests."""
    cfg = config or FusionConfig()
    x = _Inputs(depths, normals, K, cams_from_object, colors, cfg, overlap)
    n, H, W, K = x.n, x.H, x.W, x.K
    fused_px = np.zeros((n, H, W), bool)
    fused_img = [False] * n
    cos_max = math.cos(math.radians(cfg.max_normal_error))
    stat = np.median if cfg.statistic == "median" else np.mean
    out = []
    image = 0
    while image >= 0:
        for r0 in range(H):
            for c0 in range(W):
                stack = [(image, r0, c0, 0)]
                members = []
                ref_X = ref_n = None
                while stack:
                    j, r, c, level = stack.pop()
                    if fused_px[j, r, c] or x.D[j, r, c] <= 0:
                        continue
                    d = x.D[j, r, c]
                    if level > 0:
                        Y = x.R[j] @ ref_X + x.t[j]
                        pu = (K[0, 0] * Y[0] + K[0, 1] * Y[1]) / Y[2] + K[0, 2]
                        pv = K[1, 1] * Y[1] / Y[2] + K[1, 2]
                        if abs((Y[2] - d) / d) > cfg.max_depth_error:
                            continue
                        if (pu - c) ** 2 + (pv - r) ** 2 > cfg.max_reproj_error ** 2:
                            continue
                        if float(ref_n @ x.N[j, r, c]) < cos_max:
                            continue
                    fused_px[j, r, c] = True
                    members.append((j, r, c))
                    if level == 0:
                        ref_X, ref_n = x.P[j, r, c], x.N[j, r, c]
                    if len(members) >= cfg.max_num_pixels:
                        break
                    if level + 1 >= cfg.max_traversal_depth:
                        continue
                    for k in x.overlap[j]:
                        if k < 0 or fused_img[k]:
                            continue
                        Y = x.R[k] @ x.P[j, r, c] + x.t[k]
                        cu = _round_away((K[0, 0] * Y[0] + K[0, 1] * Y[1]) / Y[2] + K[0, 2])
                        cv = _round_away(K[1, 1] * Y[1] / Y[2] + K[1, 2])
                        if 0 <= cu < W and 0 <= cv < H:
                            stack.append((int(k), int(cv), int(cu), level + 1))
                if len(members) >= cfg.min_num_pixels:
                    idx = tuple(np.array(members).T)
                    nrm = stat(x.N[idx], axis=0)
                    norm = float(np.linalg.norm(nrm))
                    if norm < np.finfo(np.float32).eps:
                        continue
                    col = np.clip(np.round(stat(x.C[idx].astype(np.float64), axis=0)), 0, 255)
                    out.append((stat(x.P[idx], axis=0), nrm / norm, col, len({m[0] for m in members})))
        fused_img[image] = True
        image = next((int(k) for k in x.overlap[image] if k >= 0 and not fused_img[k]),
                     next((i for i in range(n) if not fused_img[i]), -1))
    if not out:
        return FusedPoints(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.int32))
    return FusedPoints(np.array([o[0] for o in out]), np.array([o[1] for o in out]),
                       np.array([o[2] for o in out], np.uint8), np.array([o[3] for o in out], np.int32))


@nb.njit(cache=True)
def _round_away_nb(x):
    return math.copysign(math.floor(abs(x) + 0.5), x)


@nb.njit(cache=True, error_model="numpy")
def _fuse_kernel(D, P, N, C, R, t, K, overlap, min_num_pixels, max_num_pixels, max_traversal_depth,
                 max_reproj_error, max_depth_error, cos_max, use_median):
    n, H, W = D.shape
    L = overlap.shape[1]
    fused_px = np.zeros((n, H, W), np.bool_)
    fused_img = np.zeros(n, np.bool_)
    cap = 1
    for j in range(n):
        for r in range(H):
            for c in range(W):
                if D[j, r, c] > 0:
                    cap += 1
    cap = cap // min_num_pixels + 1
    oxyz = np.empty((cap, 3))
    onrm = np.empty((cap, 3))
    ocol = np.empty((cap, 3), np.uint8)
    oviews = np.empty(cap, np.int32)
    npts = 0
    scap = 1024
    sj = np.empty(scap, np.int64)
    sr = np.empty(scap, np.int64)
    sc = np.empty(scap, np.int64)
    sl = np.empty(scap, np.int64)
    mj = np.empty(max_num_pixels, np.int64)
    mr = np.empty(max_num_pixels, np.int64)
    mc = np.empty(max_num_pixels, np.int64)
    seen = np.zeros(n, np.bool_)
    vals = np.empty(max_num_pixels)
    max_r2 = max_reproj_error * max_reproj_error
    image = 0
    while image >= 0:
        for r0 in range(H):
            for c0 in range(W):
                if fused_px[image, r0, c0] or D[image, r0, c0] <= 0:
                    continue
                top = 0
                sj[0], sr[0], sc[0], sl[0] = image, r0, c0, 0
                top = 1
                m = 0
                rX0 = rX1 = rX2 = 0.0
                rn0 = rn1 = rn2 = 0.0
                while top > 0:
                    top -= 1
                    j, r, c, level = sj[top], sr[top], sc[top], sl[top]
                    d = D[j, r, c]
                    if fused_px[j, r, c] or d <= 0:
                        continue
                    if level > 0:
                        Y0 = R[j, 0, 0] * rX0 + R[j, 0, 1] * rX1 + R[j, 0, 2] * rX2 + t[j, 0]
                        Y1 = R[j, 1, 0] * rX0 + R[j, 1, 1] * rX1 + R[j, 1, 2] * rX2 + t[j, 1]
                        Y2 = R[j, 2, 0] * rX0 + R[j, 2, 1] * rX1 + R[j, 2, 2] * rX2 + t[j, 2]
                        if abs((Y2 - d) / d) > max_depth_error:
                            continue
                        pu = (K[0, 0] * Y0 + K[0, 1] * Y1) / Y2 + K[0, 2]
                        pv = K[1, 1] * Y1 / Y2 + K[1, 2]
                        if (pu - c) ** 2 + (pv - r) ** 2 > max_r2:
                            continue
                        if rn0 * N[j, r, c, 0] + rn1 * N[j, r, c, 1] + rn2 * N[j, r, c, 2] < cos_max:
                            continue
                    fused_px[j, r, c] = True
                    mj[m], mr[m], mc[m] = j, r, c
                    m += 1
                    if level == 0:
                        rX0, rX1, rX2 = P[j, r, c, 0], P[j, r, c, 1], P[j, r, c, 2]
                        rn0, rn1, rn2 = N[j, r, c, 0], N[j, r, c, 1], N[j, r, c, 2]
                    if m >= max_num_pixels:
                        break
                    if level + 1 >= max_traversal_depth:
                        continue
                    X0, X1, X2 = P[j, r, c, 0], P[j, r, c, 1], P[j, r, c, 2]
                    for q in range(L):
                        k = overlap[j, q]
                        if k < 0 or fused_img[k]:
                            continue
                        Y0 = R[k, 0, 0] * X0 + R[k, 0, 1] * X1 + R[k, 0, 2] * X2 + t[k, 0]
                        Y1 = R[k, 1, 0] * X0 + R[k, 1, 1] * X1 + R[k, 1, 2] * X2 + t[k, 1]
                        Y2 = R[k, 2, 0] * X0 + R[k, 2, 1] * X1 + R[k, 2, 2] * X2 + t[k, 2]
                        cu = _round_away_nb((K[0, 0] * Y0 + K[0, 1] * Y1) / Y2 + K[0, 2])
                        cv = _round_away_nb(K[1, 1] * Y1 / Y2 + K[1, 2])
                        if not (cu >= 0 and cu < W and cv >= 0 and cv < H):
                            continue
                        if top == scap:  # grow the stack
                            scap *= 2
                            sj2, sr2, sc2, sl2 = np.empty(scap, np.int64), np.empty(scap, np.int64), np.empty(scap, np.int64), np.empty(scap, np.int64)
                            sj2[:top], sr2[:top], sc2[:top], sl2[:top] = sj[:top], sr[:top], sc[:top], sl[:top]
                            sj, sr, sc, sl = sj2, sr2, sc2, sl2
                        sj[top], sr[top], sc[top], sl[top] = k, int(cv), int(cu), level + 1
                        top += 1
                if m < min_num_pixels:
                    continue
                nrm = np.empty(3)
                for a in range(3):
                    for i in range(m):
                        vals[i] = N[mj[i], mr[i], mc[i], a]
                    nrm[a] = np.median(vals[:m]) if use_median else np.mean(vals[:m])
                norm = math.sqrt(nrm[0] ** 2 + nrm[1] ** 2 + nrm[2] ** 2)
                if norm < 1.1920929e-07:
                    continue
                for a in range(3):
                    for i in range(m):
                        vals[i] = P[mj[i], mr[i], mc[i], a]
                    oxyz[npts, a] = np.median(vals[:m]) if use_median else np.mean(vals[:m])
                    onrm[npts, a] = nrm[a] / norm
                    for i in range(m):
                        vals[i] = C[mj[i], mr[i], mc[i], a]
                    v = np.median(vals[:m]) if use_median else np.mean(vals[:m])
                    ocol[npts, a] = np.uint8(min(max(np.round(v), 0.0), 255.0))
                seen[:] = False
                nv = 0
                for i in range(m):
                    if not seen[mj[i]]:
                        seen[mj[i]] = True
                        nv += 1
                oviews[npts] = nv
                npts += 1
        fused_img[image] = True
        nxt = -1
        for q in range(L):
            k = overlap[image, q]
            if k >= 0 and not fused_img[k]:
                nxt = k
                break
        if nxt < 0:
            for k in range(n):
                if not fused_img[k]:
                    nxt = k
                    break
        image = nxt
    return oxyz[:npts].copy(), onrm[:npts].copy(), ocol[:npts].copy(), oviews[:npts].copy()


def fuse(depths: Sequence, normals: Sequence, K, cams_from_object: Sequence[np.ndarray],
         colors: Sequence | None = None, config: FusionConfig | None = None,
         overlap: Sequence[Sequence[int]] | None = None) -> FusedPoints:
    """Fuse per-view ``depth (H, W)`` (camera z, 0 = none) and ``normal (3, H, W)`` (camera frame) maps.

    Args:
        depths, normals: per view, same size; ``cams_from_object``: per view ``(4, 4)``; ``K (3, 3)``
            shared (pixel centres at integer coordinates).
        colors: optional per view ``(H, W, 3)`` uint8 or float in [0, 1]; grey otherwise.
        overlap: optional per view the overlapping views, best first (default: nearest by
            optical-axis angle, ``config.check_num_images`` of them).
    """
    cfg = config or FusionConfig()
    x = _Inputs(depths, normals, K, cams_from_object, colors, cfg, overlap)
    xyz, nrm, col, views = _fuse_kernel(x.D, x.P, x.N, x.C, x.R, x.t, x.K, x.overlap, int(cfg.min_num_pixels),
                                        int(cfg.max_num_pixels), int(cfg.max_traversal_depth), float(cfg.max_reproj_error),
                                        float(cfg.max_depth_error), math.cos(math.radians(cfg.max_normal_error)),
                                        cfg.statistic == "median")
    return FusedPoints(xyz, nrm, col, views)
