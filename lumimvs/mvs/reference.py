"""Slow, obvious float64 versions of the PatchMatch cost and of one propagation step (for tests).

Plain loops over channels, window pixels and sources; no vectorisation, no torch. The rules are
those documented in ``lumimvs.mvs.patchmatch``.
"""

from __future__ import annotations

import math

import numpy as np

from lumimvs.mvs.config import MAX_COST, PatchMatchConfig
from lumimvs.mvs.context import window_offsets
from lumimvs.mvs.patchmatch import propagation_neighbours


def bilinear_zero(img: np.ndarray, u: float, v: float) -> np.ndarray:
    """Bilinear sample of a ``(C, H, W)`` image at ``(u, v)``, zero outside the pixel grid."""
    C, H, W = img.shape
    u0, v0 = math.floor(u), math.floor(v)
    fu, fv = u - u0, v - v0
    out = np.zeros(C)
    for dv, wv in ((0, 1 - fv), (1, fv)):
        for du, wu in ((0, 1 - fu), (1, fu)):
            yy, xx = v0 + dv, u0 + du
            if 0 <= yy < H and 0 <= xx < W:
                out += wv * wu * img[:, yy, xx]
    return out


def project(K: np.ndarray, X: np.ndarray) -> tuple[float, float, float]:
    z = X[2]
    u = (K[0, 0] * X[0] + K[0, 1] * X[1]) / z + K[0, 2]
    v = K[1, 1] * X[1] / z + K[1, 2]
    return u, v, z


def ray(K: np.ndarray, x: float, y: float) -> np.ndarray:
    return np.linalg.solve(K, np.array([x, y, 1.0]))


def reference_ncc_cost(ref: np.ndarray, src: np.ndarray, K: np.ndarray, src_from_ref: np.ndarray, y: int, x: int,
                       depth: float, normal: np.ndarray, config: PatchMatchConfig, image_rms: float | None = None) -> tuple[float, bool]:
    """``(1 - NCC [+ the mean term of PatchMatchConfig.mean_sigma] clamped to [0, 2], variance ok)`` of one hypothesis at pixel ``(y, x)`` for one source.

    The window is sampled through the plane (``normal . X = normal . (depth * ray)``) only; the
    validity tests of the centre projection are in :func:`reference_source_cost`. ``image_rms``: the
    RMS channel deviation that ``config.mean_sigma`` is relative to (None: of the whole ``ref``).
    """
    ref, src, K = (np.asarray(a, np.float64) for a in (ref, src, K))
    normal = np.asarray(normal, np.float64)
    C, H, W = ref.shape
    R, t = src_from_ref[:3, :3], src_from_ref[:3, 3]
    ss = config.effective_sigma_spatial
    Xp = depth * ray(K, x, y)
    h = normal @ Xp
    offs = window_offsets(config.window_radius, config.window_step)
    weights, rvals, svals = [], [], []
    for dy, dx in offs:
        qy, qx = y + dy, x + dx
        if not (0 <= qy < H and 0 <= qx < W):
            continue  # window pixels outside the reference image do not count
        r = ref[:, qy, qx]
        dcol2 = sum((r[c] - ref[c, y, x]) ** 2 for c in range(C)) / C
        w = -(dy * dy + dx * dx) / (2 * ss * ss) - dcol2 / (2 * config.sigma_color ** 2)  # log weight
        rq = ray(K, qx, qy)
        den = normal @ rq
        s = np.zeros(C)
        if den < -1e-12 and h < 0:
            Xq = (h / den) * rq
            Y = R @ Xq + t
            u, v, z = project(K, Y)
            if z > 0:
                s = bilinear_zero(src, u, v)
        weights.append(w)
        rvals.append(r)
        svals.append(s)
    lmax = max(weights)
    weights = [math.exp(w - lmax) for w in weights]
    wsum = sum(weights)
    weights = [w / wsum for w in weights]
    num, var_r, var_s, dmean2 = 0.0, 0.0, 0.0, 0.0
    for c in range(C):
        mr = sum(w * r[c] for w, r in zip(weights, rvals))
        ms = sum(w * s[c] for w, s in zip(weights, svals))
        num += sum(w * (r[c] - mr) * (s[c] - ms) for w, r, s in zip(weights, rvals, svals))
        var_r += sum(w * (r[c] - mr) ** 2 for w, r in zip(weights, rvals))
        var_s += sum(w * (s[c] - ms) ** 2 for w, s in zip(weights, svals))
        dmean2 += (ms - mr) ** 2
    ok = var_r >= config.min_variance and var_s >= config.min_variance
    if not ok:
        return MAX_COST, False
    ncc = num / math.sqrt(var_r * var_s)
    cost = 1 - ncc
    if image_rms is None:
        image_rms = float(np.sqrt(ref.reshape(C, -1).var(axis=1).mean()))
    if (config.mean_sigma or 0) > 0 and image_rms > 0:
        cost += 1 - math.exp(-dmean2 / (2 * C * (config.mean_sigma * image_rms) ** 2))
    return min(max(cost, 0.0), MAX_COST), True


def reference_source_cost(ref, src, K, src_from_ref, y, x, depth, normal, config: PatchMatchConfig,
                          src_mask=None, src_depth=None, image_rms: float | None = None) -> tuple[float, float, float]:
    """``(photometric cost, cos triangulation angle, forward-backward error)`` for one source.

    The cost is MAX_COST for an invalid source: centre behind the source or outside its image /
    mask, triangulation angle below ``min_triangulation_angle``, back-facing plane, low variance.
    """
    _, H, W = ref.shape
    R, t = src_from_ref[:3, :3], src_from_ref[:3, 3]
    normal = np.asarray(normal, np.float64)
    Xp = depth * ray(K, x, y)
    u, v, z = project(K, R @ Xp + t)
    valid = z > 0 and 0 <= u <= W - 1 and 0 <= v <= H - 1
    if valid and src_mask is not None:
        valid = bool(src_mask[min(max(round(v), 0), H - 1), min(max(round(u), 0), W - 1)])
    c_src = -R.T @ t
    a, b = -Xp, c_src - Xp
    cos_tri = float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))
    if cos_tri > math.cos(math.radians(config.min_triangulation_angle)):
        valid = False
    if normal @ b <= 0 or normal @ Xp >= 0:  # back-facing for the source or the reference
        valid = False
    cost, ok = reference_ncc_cost(ref, src, K, src_from_ref, y, x, depth, normal, config, image_rms)
    if not (valid and ok):
        cost = MAX_COST
    fb = math.inf
    if src_depth is not None and valid:
        ui, vi = min(max(round(u), 0), W - 1), min(max(round(v), 0), H - 1)
        ds = float(src_depth[vi, ui])
        if ds > 0:
            Xs = ds * ray(K, u, v)
            Xr = R.T @ (Xs - t)
            ub, vb, zb = project(K, Xr)
            if zb > 0:
                fb = math.hypot(ub - x, vb - y)
    return cost, cos_tri, fb


def reference_multiview_cost(ref, srcs, K, src_from_refs, y, x, depth, normal, config: PatchMatchConfig,
                             src_masks=None, src_depths=None, image_rms: float | None = None,
                             selected: list[int] | None = None, return_selected: bool = False):
    """Mean of the ``top_k_views`` best per-source costs, each clamped at ``cost_truncation`` (plus
    the geometric term with ``src_depths``); with ``selected``, the mean over those sources.
    ``return_selected``: also return the sources used (ties: the lower index)."""
    costs = []
    for i, (src, rel) in enumerate(zip(srcs, src_from_refs)):
        m = None if src_masks is None else src_masks[i]
        sd = None if src_depths is None else src_depths[i]
        c, _, fb = reference_source_cost(ref, src, K, rel, y, x, depth, normal, config, m, sd, image_rms)
        if config.cost_truncation is not None:
            c = min(c, config.cost_truncation)
        if src_depths is not None:
            c += config.geom_consistency_regularizer * min(fb, config.geom_consistency_max_cost)
        costs.append(c)
    if selected is None:
        k = min(config.top_k_views, len(costs))
        selected = sorted(range(len(costs)), key=lambda i: costs[i])[:k]  # sorted() is stable
    cost = sum(costs[i] for i in selected) / len(selected)
    return (cost, selected) if return_selected else cost


def reference_propagation_step(ref, srcs, K, src_from_refs, depth, normal, cost, color: int,
                               config: PatchMatchConfig, dmin: float, dmax: float, mask=None, image_rms=None):
    """One propagation half-pass on copies of ``depth (H, W)``, ``normal (3, H, W)``, ``cost (H, W)``.

    Every pixel of ``color`` (``(x + y) % 2``) inside ``mask`` tries the plane of each propagation
    neighbour (in ``propagation_neighbours`` order), re-intersected with its own ray; a candidate
    replaces the current hypothesis only if its cost is strictly smaller. With ``view_selection =
    "pixel"`` the current hypothesis' cost is re-taken and its sources serve every candidate.
    """
    depth, normal, cost = depth.astype(np.float64).copy(), normal.astype(np.float64).copy(), cost.astype(np.float64).copy()
    H, W = depth.shape
    old_d, old_n = depth.copy(), normal.copy()
    for y in range(H):
        for x in range(W):
            if (x + y) % 2 != color or (mask is not None and not mask[y, x]):
                continue
            rp = ray(K, x, y)
            best, bd, bn = cost[y, x], depth[y, x], normal[:, y, x].copy()
            selected = None
            if config.view_selection == "pixel":  # the current hypothesis' sources serve every candidate
                best, selected = reference_multiview_cost(ref, srcs, K, src_from_refs, y, x, bd, bn, config,
                                                          image_rms=image_rms, return_selected=True)
            for dy, dx in propagation_neighbours(config.propagation_distances):
                ny, nx = y + dy, x + dx
                if not (0 <= ny < H and 0 <= nx < W) or old_d[ny, nx] <= 0:
                    continue
                nq = old_n[:, ny, nx]
                Xq = old_d[ny, nx] * ray(K, nx, ny)
                den = nq @ rp
                if den >= -1e-12:
                    continue
                dp = (nq @ Xq) / den
                if not dmin <= dp <= dmax:
                    continue
                c = reference_multiview_cost(ref, srcs, K, src_from_refs, y, x, dp, nq, config, image_rms=image_rms,
                                             selected=selected)
                if c < best:
                    best, bd, bn = c, dp, nq.copy()
            cost[y, x], depth[y, x], normal[:, y, x] = best, bd, bn
    return depth, normal, cost
