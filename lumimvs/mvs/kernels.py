"""Fused CPU kernels (numba) of the PatchMatch multi-view cost.

The same cost as :func:`lumimvs.mvs.patchmatch.source_costs` / ``aggregate_costs`` (see the module
docstring of ``patchmatch`` for the rules), computed per (pixel, hypothesis) in one pass: the
reference-window statistics of a pixel once, then per hypothesis and source the plane-induced
homography, the bilinear (zero-padded) source samples inside the window loop and the weighted
sums of the multi-channel NCC, the centre validity tests and, in the geometric pass, the
forward-backward term, and finally the mean of the ``top_k`` smallest per-source costs (or, with
per-pixel view selection, of the first hypothesis' ``top_k`` sources).

Differences from the torch path are float rounding only: the kernel accumulates in float64 (the
torch path in the images' dtype), samples at pixel coordinates (``grid_sample`` goes through the
normalised grid), and skips the window sums of sources that are invalid at the centre (their cost
is ``MAX_COST`` whatever the sums).

Images are read as ``(S, H + 2, W + 2, C)`` arrays with a zero border (channels contiguous,
float32 or float64; the border makes the bilinear taps branch-free). All
functions are module-level ``njit(cache=True)`` so that the compiled code is cached on disk.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

import lumimvs.numba_setup  # noqa: F401  (the threading layer, before any kernel runs)

MAX_COST = 2.0
# no 'nnan' / 'ninf': the forward-backward error is inf where undefined
_FM = {"nsz", "arcp", "contract", "reassoc"}


@nb.njit(cache=True, fastmath=_FM)
def _round_half_even(v):
    r = math.floor(v + 0.5)
    if r - v == 0.5 and (r % 2.0) != 0.0:
        r -= 1.0
    return r


@nb.njit(cache=True, fastmath=_FM)
def _ref_window(ref, cy, cx, offy, offx, spatial, color_norm, qxs, qys, qxf, qyf, ws, wrc, mr):
    """Bilateral weights and centred, weighted reference values of the window of ``(cy, cx)``.

    Fills the first ``nin`` entries of ``qxs, qys, ws`` and ``wrc[:nin * C]`` (the window pixels
    inside the image, in window order) and ``mr[:C]``; returns ``(nin, var_r)``.
    """
    H, W, C = ref.shape
    N = offy.shape[0]
    nin = 0
    wsum = 0.0
    lmax = 0.0
    for n in range(N):
        qy = cy + offy[n]
        qx = cx + offx[n]
        if qy < 0 or qy >= H or qx < 0 or qx >= W:
            continue
        d2 = 0.0
        for c in range(C):
            dc = float(ref[qy, qx, c]) - float(ref[cy, cx, c])
            d2 += dc * dc
        lw = spatial[n] - d2 / C * color_norm
        qxs[nin] = qx
        qys[nin] = qy
        qxf[nin] = qx
        qyf[nin] = qy
        ws[nin] = lw
        lmax = lw if nin == 0 or lw > lmax else lmax
        nin += 1
    # weights relative to the largest: the same normalised weights, and no 0 / 0 where every
    # window pixel differs strongly from the centre (a window of step 2 and odd radius omits it)
    for i in range(nin):
        ws[i] = math.exp(ws[i] - lmax)
        wsum += ws[i]
    for c in range(C):
        mr[c] = 0.0
    for i in range(nin):
        ws[i] /= wsum
        for c in range(C):
            mr[c] += ws[i] * ref[qys[i], qxs[i], c]
    var_r = 0.0
    for i in range(nin):
        for c in range(C):
            rc = ref[qys[i], qxs[i], c] - mr[c]
            wrc[i * C + c] = ws[i] * rc
            var_r += ws[i] * rc * rc
    return nin, var_r


@nb.njit(cache=True, fastmath=_FM)
def _hyp_sources(ref, srcp, S, H, W, C, src_mask, has_mask, src_depth, geometric, K, Kinv, R, t, centers,
                 cy, cx, d, n0, n1, n2, nin, qxs, qys, qxf, qyf, ws, wrc, mr, var_r, cos_min_tri, min_variance,
                 mean_norm, cost_s, cos_s, fb_s, tb, tw):
    """Per-source photometric cost, cos triangulation angle and forward-backward error of one
    hypothesis (depth ``d``, normal ``(n0, n1, n2)``) at pixel ``(cy, cx)``. ``srcp``: the sources
    flattened from ``(S, H + 2, W + 2, C)`` with a zero border of one pixel."""
    Hp, Wp = H + 2, W + 2
    # centre ray and point, plane n.X = h
    rx = Kinv[0, 0] * cx + Kinv[0, 1] * cy + Kinv[0, 2]
    ry = Kinv[1, 0] * cx + Kinv[1, 1] * cy + Kinv[1, 2]
    rz = Kinv[2, 0] * cx + Kinv[2, 1] * cy + Kinv[2, 2]
    X0, X1, X2 = d * rx, d * ry, d * rz
    h = n0 * X0 + n1 * X1 + n2 * X2
    hs = h if abs(h) > 1e-12 else -1e-12
    # n . K^-1 [qx, qy, 1] = a0 qx + a1 qy + a2
    a0 = n0 * Kinv[0, 0] + n1 * Kinv[1, 0] + n2 * Kinv[2, 0]
    a1 = n0 * Kinv[0, 1] + n1 * Kinv[1, 1] + n2 * Kinv[2, 1]
    a2 = n0 * Kinv[0, 2] + n1 * Kinv[1, 2] + n2 * Kinv[2, 2]
    nref = math.sqrt(X0 * X0 + X1 * X1 + X2 * X2)
    M = np.empty((3, 3))
    Hm = np.empty((3, 3))
    for s in range(S):
        # centre validity: in front, inside the image (and mask), triangulation angle, facing
        Y0 = R[s, 0, 0] * X0 + R[s, 0, 1] * X1 + R[s, 0, 2] * X2 + t[s, 0]
        Y1 = R[s, 1, 0] * X0 + R[s, 1, 1] * X1 + R[s, 1, 2] * X2 + t[s, 1]
        Y2 = R[s, 2, 0] * X0 + R[s, 2, 1] * X1 + R[s, 2, 2] * X2 + t[s, 2]
        zs = Y2 if abs(Y2) > 1e-12 else 1e-12
        up = (K[0, 0] * Y0 + K[0, 1] * Y1) / zs + K[0, 2]
        vp = K[1, 1] * Y1 / zs + K[1, 2]
        valid = Y2 > 0 and up >= 0 and up <= W - 1 and vp >= 0 and vp <= H - 1
        ui = 0
        vi = 0
        if has_mask or geometric:
            ui = int(min(max(_round_half_even(up), 0.0), W - 1.0)) if up == up else 0
            vi = int(min(max(_round_half_even(vp), 0.0), H - 1.0)) if vp == vp else 0
        if has_mask and valid:
            valid = src_mask[s, vi, ui] != 0
        b0, b1, b2 = centers[s, 0] - X0, centers[s, 1] - X1, centers[s, 2] - X2
        nsrc = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        ct = -(X0 * b0 + X1 * b1 + X2 * b2) / max(nref * nsrc, 1e-12)
        cos_s[s] = ct
        if ct > cos_min_tri:
            valid = False
        if not (n0 * b0 + n1 * b1 + n2 * b2 > 0 and h < 0):
            valid = False
        fb = np.inf
        if geometric and valid:
            ds = src_depth[s, vi, ui]
            if ds > 0:
                Xs0 = ds * (Kinv[0, 0] * up + Kinv[0, 1] * vp + Kinv[0, 2]) - t[s, 0]
                Xs1 = ds * (Kinv[1, 0] * up + Kinv[1, 1] * vp + Kinv[1, 2]) - t[s, 1]
                Xs2 = ds * (Kinv[2, 0] * up + Kinv[2, 1] * vp + Kinv[2, 2]) - t[s, 2]
                Z0 = R[s, 0, 0] * Xs0 + R[s, 1, 0] * Xs1 + R[s, 2, 0] * Xs2
                Z1 = R[s, 0, 1] * Xs0 + R[s, 1, 1] * Xs1 + R[s, 2, 1] * Xs2
                Z2 = R[s, 0, 2] * Xs0 + R[s, 1, 2] * Xs1 + R[s, 2, 2] * Xs2
                zb = Z2 if abs(Z2) > 1e-12 else 1e-12
                ub = (K[0, 0] * Z0 + K[0, 1] * Z1) / zb + K[0, 2]
                vb = K[1, 1] * Z1 / zb + K[1, 2]
                if Z2 > 0:
                    fb = math.sqrt((ub - cx) ** 2 + (vb - cy) ** 2)
        fb_s[s] = fb
        if not valid or var_r < min_variance:
            cost_s[s] = MAX_COST
            continue
        # plane-induced homography K (R + t n^T / h) K^-1
        for i in range(3):
            for j in range(3):
                nj = n0 if j == 0 else (n1 if j == 1 else n2)
                M[i, j] = R[s, i, j] + t[s, i] * nj / hs
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for k in range(3):
                    acc += M[i, k] * Kinv[k, j]
                Hm[i, j] = acc
        H00 = K[0, 0] * Hm[0, 0] + K[0, 1] * Hm[1, 0] + K[0, 2] * Hm[2, 0]
        H01 = K[0, 0] * Hm[0, 1] + K[0, 1] * Hm[1, 1] + K[0, 2] * Hm[2, 1]
        H02 = K[0, 0] * Hm[0, 2] + K[0, 1] * Hm[1, 2] + K[0, 2] * Hm[2, 2]
        H10 = K[1, 0] * Hm[0, 0] + K[1, 1] * Hm[1, 0] + K[1, 2] * Hm[2, 0]
        H11 = K[1, 0] * Hm[0, 1] + K[1, 1] * Hm[1, 1] + K[1, 2] * Hm[2, 1]
        H12 = K[1, 0] * Hm[0, 2] + K[1, 1] * Hm[1, 2] + K[1, 2] * Hm[2, 2]
        H20 = K[2, 0] * Hm[0, 0] + K[2, 1] * Hm[1, 0] + K[2, 2] * Hm[2, 0]
        H21 = K[2, 0] * Hm[0, 1] + K[2, 1] * Hm[1, 1] + K[2, 2] * Hm[2, 1]
        H22 = K[2, 0] * Hm[0, 2] + K[2, 1] * Hm[1, 2] + K[2, 2] * Hm[2, 2]
        # pass 1: bilinear taps of every window sample into the zero-padded source (offset 1 pixel);
        # samples that miss the plane or the image read 0 (all tap weights 0)
        for i in range(nin):  # branch-free (selects), so that LLVM can vectorise it
            qx = qxf[i]
            qy = qyf[i]
            hw = H20 * qx + H21 * qy + H22
            ok = (a0 * qx + a1 * qy + a2 < -1e-12) & (hw > 1e-12)
            inv = 1.0 / (hw if ok else 1.0)
            u = (H00 * qx + H01 * qy + H02) * inv
            v = (H10 * qx + H11 * qy + H12) * inv
            inb = ok & (u > -1.0) & (u < W) & (v > -1.0) & (v < H)
            u = u if inb else -0.5
            v = v if inb else -0.5
            fu0 = math.floor(u)
            fv0 = math.floor(v)
            fu = u - fu0
            fv = v - fv0
            g = 1.0 if inb else 0.0
            tb[i] = ((s * Hp + int(fv0) + 1) * Wp + int(fu0) + 1) * C
            tw[4 * i] = g * (1 - fv) * (1 - fu)
            tw[4 * i + 1] = g * (1 - fv) * fu
            tw[4 * i + 2] = g * fv * (1 - fu)
            tw[4 * i + 3] = g * fv * fu
        # pass 2: weighted sums (independent accumulators per channel: no long dependency chains)
        WC = Wp * C
        if C == 4:
            m0 = m1 = m2 = m3 = 0.0
            e0 = e1 = e2_ = e3 = 0.0
            c0 = c1 = c2 = c3 = 0.0
            mr0, mr1, mr2, mr3 = mr[0], mr[1], mr[2], mr[3]
            # unsigned indices: numba then skips the negative-index wraparound of every load
            # (docs/results.md, "Speed" of the multi-view stereo)
            uWC = np.uint64(WC)
            for i in range(nin):
                b = np.uint64(tb[i])
                t0, t1, t2, t3 = tw[4 * i], tw[4 * i + 1], tw[4 * i + 2], tw[4 * i + 3]
                w = ws[i]
                d0 = t0 * srcp[b] + t1 * srcp[b + np.uint64(4)] + t2 * srcp[b + uWC] + t3 * srcp[b + uWC + np.uint64(4)] - mr0
                d1 = t0 * srcp[b + np.uint64(1)] + t1 * srcp[b + np.uint64(5)] + t2 * srcp[b + uWC + np.uint64(1)] + t3 * srcp[b + uWC + np.uint64(5)] - mr1
                d2 = t0 * srcp[b + np.uint64(2)] + t1 * srcp[b + np.uint64(6)] + t2 * srcp[b + uWC + np.uint64(2)] + t3 * srcp[b + uWC + np.uint64(6)] - mr2
                d3 = t0 * srcp[b + np.uint64(3)] + t1 * srcp[b + np.uint64(7)] + t2 * srcp[b + uWC + np.uint64(3)] + t3 * srcp[b + uWC + np.uint64(7)] - mr3
                wd0, wd1, wd2, wd3 = w * d0, w * d1, w * d2, w * d3
                m0 += wd0
                m1 += wd1
                m2 += wd2
                m3 += wd3
                e0 += wd0 * d0
                e1 += wd1 * d1
                e2_ += wd2 * d2
                e3 += wd3 * d3
                c0 += wrc[4 * i] * d0
                c1 += wrc[4 * i + 1] * d1
                c2 += wrc[4 * i + 2] * d2
                c3 += wrc[4 * i + 3] * d3
            e2 = (e0 + e1) + (e2_ + e3)
            cov = (c0 + c1) + (c2 + c3)
            msq = (m0 * m0 + m1 * m1) + (m2 * m2 + m3 * m3)
        else:
            e2 = 0.0
            cov = 0.0
            msq = 0.0
            for c in range(C):
                mrc = mr[c]
                msc = 0.0
                ec = 0.0
                cc = 0.0
                for i in range(nin):
                    b = tb[i] + c
                    sv = (tw[4 * i] * srcp[b] + tw[4 * i + 1] * srcp[b + C]
                          + tw[4 * i + 2] * srcp[b + WC] + tw[4 * i + 3] * srcp[b + WC + C])
                    dc = sv - mrc
                    wd = ws[i] * dc
                    msc += wd
                    ec += wd * dc
                    cc += wrc[i * C + c] * dc
                msq += msc * msc
                e2 += ec
                cov += cc
        var_s = e2 - msq
        if var_s < min_variance:
            cost_s[s] = MAX_COST
            continue
        ncc = cov / math.sqrt(max(var_r * var_s, 1e-30))
        c = 1.0 - ncc
        if mean_norm > 0.0:  # msq = |m_src - m_ref|^2 of the weighted window means
            c += 1.0 - math.exp(-msq * mean_norm)
        cost_s[s] = min(max(c, 0.0), MAX_COST)


@nb.njit(cache=True, inline="always")
def _scratch(N, C, S):
    """One pixel's work arrays: window taps (``N``), channels (``C``) and per-source results (``S``).
    Inlined, so that numba sees the allocations in the parallel loop (and may hoist them) as before."""
    return (np.empty(N, np.int64), np.empty(N, np.int64), np.empty(N), np.empty(N), np.empty(N), np.empty(N * C),
            np.empty(C), np.empty(N, np.int64), np.empty(4 * N), np.empty(S), np.empty(S), np.empty(S))


@nb.njit(parallel=True, cache=True, fastmath=_FM)
def multiview_costs(ref, srcp, S, H, W, src_mask, has_mask, src_depth, geometric, K, Kinv, R, t, centers, offy, offx,
                    spatial, color_norm, y, x, depth, normal, active, cos_min_tri, min_variance, mean_norm, top_k,
                    cost_max, shared, regularizer, geom_max_cost, out):
    """``out (M, P)``: multi-view cost of hypothesis ``m`` (``depth (M, P)``, ``normal (M, P, 3)``) at
    pixel ``(y[p], x[p])``; where ``active[m, p]`` is false the entry is left untouched. With
    ``shared`` the k best sources of hypothesis 0 (which must be active) serve every hypothesis."""
    C = ref.shape[2]
    N = offy.shape[0]
    Mh, P = depth.shape
    k = min(top_k, S)
    for p in nb.prange(P):
        qxs, qys, qxf, qyf, ws, wrc, mr, tb, tw, cost_s, cos_s, fb_s = _scratch(N, C, S)
        order = np.empty(S, np.int64)
        cy, cx = y[p], x[p]
        nin, var_r = _ref_window(ref, cy, cx, offy, offx, spatial, color_norm, qxs, qys, qxf, qyf, ws, wrc, mr)
        for m in range(Mh):
            if not active[m, p]:
                continue
            _hyp_sources(ref, srcp, S, H, W, C, src_mask, has_mask, src_depth, geometric, K, Kinv, R, t, centers,
                         cy, cx, depth[m, p], normal[m, p, 0], normal[m, p, 1], normal[m, p, 2], nin, qxs, qys, qxf, qyf,
                         ws, wrc, mr, var_r, cos_min_tri, min_variance, mean_norm, cost_s, cos_s, fb_s, tb, tw)
            for s in range(S):
                cost_s[s] = min(cost_s[s], cost_max)
            if geometric:
                for s in range(S):
                    cost_s[s] += regularizer * min(fb_s[s], geom_max_cost)
            tot = 0.0
            if shared and m > 0:  # hypothesis 0's sources
                for j in range(k):
                    tot += cost_s[order[j]]
            else:  # the k smallest: a stable partial selection sort of the indices (ties: lower index first)
                for i in range(S):
                    order[i] = i
                for j in range(k):
                    b = j
                    for i in range(j + 1, S):
                        if cost_s[order[i]] < cost_s[order[b]]:
                            b = i
                    tmp = order[b]
                    for i in range(b, j, -1):  # shift, not swap, to keep the rest in index order
                        order[i] = order[i - 1]
                    order[j] = tmp
                    tot += cost_s[tmp]
            out[m, p] = tot / k


@nb.njit(parallel=True, cache=True, fastmath=_FM)
def source_details(ref, srcp, S, H, W, src_mask, has_mask, src_depth, geometric, K, Kinv, R, t, centers, offy, offx,
                   spatial, color_norm, y, x, depth, normal, cos_min_tri, min_variance, mean_norm, costs, cos_tri, fb):
    """Per-source photometric cost, cos triangulation angle and forward-backward error ``(S, P)`` of
    one hypothesis per pixel (``depth (P,)``, ``normal (P, 3)``)."""
    C = ref.shape[2]
    N = offy.shape[0]
    P = depth.shape[0]
    for p in nb.prange(P):
        qxs, qys, qxf, qyf, ws, wrc, mr, tb, tw, cost_s, cos_s, fb_s = _scratch(N, C, S)
        cy, cx = y[p], x[p]
        nin, var_r = _ref_window(ref, cy, cx, offy, offx, spatial, color_norm, qxs, qys, qxf, qyf, ws, wrc, mr)
        _hyp_sources(ref, srcp, S, H, W, C, src_mask, has_mask, src_depth, geometric, K, Kinv, R, t, centers,
                     cy, cx, depth[p], normal[p, 0], normal[p, 1], normal[p, 2], nin, qxs, qys, qxf, qyf,
                     ws, wrc, mr, var_r, cos_min_tri, min_variance, mean_norm, cost_s, cos_s, fb_s, tb, tw)
        for s in range(S):
            costs[s, p] = cost_s[s]
            cos_tri[s, p] = cos_s[s]
            fb[s, p] = fb_s[s]


# ----------------------------------------------------------------------------------- torch glue
class KernelInputs:
    """The numpy arrays the kernels read for one reference view (built once per ``_Context``)."""

    def __init__(self, ctx):
        import torch

        # float64 images stay float64 (the kernel then matches the float64 reference to ~1e-12);
        # any other dtype is read as float32
        tdt = torch.float64 if ctx.dtype == torch.float64 else torch.float32
        self.ref = np.ascontiguousarray(ctx.ref.to(tdt).permute(1, 2, 0).numpy())
        S, H, W = ctx.S, ctx.H, ctx.W
        srcp = torch.zeros((S, H + 2, W + 2, ctx.C), dtype=tdt)  # one-pixel zero border: branch-free taps
        srcp[:, 1:-1, 1:-1] = ctx.src_stack.to(tdt).permute(0, 2, 3, 1)
        self.srcp = srcp.reshape(-1).numpy()
        if ctx.src_masks is not None:
            self.src_mask = np.ascontiguousarray(np.stack([m.numpy() for m in ctx.src_masks]).astype(np.uint8))
            self.has_mask = True
        else:
            self.src_mask = np.zeros((S, 1, 1), np.uint8)
            self.has_mask = False
        if ctx.src_depths is not None:
            self.src_depth = np.ascontiguousarray(np.stack([d.numpy() for d in ctx.src_depths]).astype(np.float64))
            self.geometric = True
        else:
            self.src_depth = np.zeros((S, 1, 1), np.float64)
            self.geometric = False
        f64 = lambda a: np.ascontiguousarray(a.numpy().astype(np.float64))  # noqa: E731
        self.K, self.Kinv = f64(ctx.K), f64(ctx.Kinv)
        self.R, self.t, self.centers = f64(ctx.R), f64(ctx.t), f64(ctx.centers)
        self.offy = np.ascontiguousarray(ctx.offy.numpy().astype(np.int64))
        self.offx = np.ascontiguousarray(ctx.offx.numpy().astype(np.int64))
        self.spatial = f64(ctx.spatial_term)
        self.color_norm = float(ctx.color_norm)
        self.cos_min_tri = float(ctx.cos_min_tri)
        cfg = ctx.cfg
        self.min_variance = float(cfg.min_variance)
        self.mean_norm = float(ctx.mean_norm)
        self.top_k = int(cfg.top_k_views)
        self.cost_max = MAX_COST if cfg.cost_truncation is None else float(cfg.cost_truncation)
        self.shared = cfg.view_selection == "pixel"
        self.regularizer = float(cfg.geom_consistency_regularizer)
        self.geom_max_cost = float(cfg.geom_consistency_max_cost)
        self.S, self.H, self.W = S, H, W

    def common(self):
        return (self.ref, self.srcp, self.S, self.H, self.W, self.src_mask, self.has_mask, self.src_depth, self.geometric, self.K, self.Kinv,
                self.R, self.t, self.centers, self.offy, self.offx, self.spatial, self.color_norm)


def _sync_threads():
    """numba threads follow torch's (``torch.set_num_threads``), capped by NUMBA_NUM_THREADS."""
    import torch

    n = max(1, min(torch.get_num_threads(), nb.config.NUMBA_NUM_THREADS))
    if nb.get_num_threads() != n:
        nb.set_num_threads(n)


def _pixels(y, x):
    return (np.ascontiguousarray(y.numpy().astype(np.int64)), np.ascontiguousarray(x.numpy().astype(np.int64)))


def hypothesis_costs(ki: KernelInputs, y, x, depth, normal, active=None):
    """Numba version of ``patchmatch.hypothesis_costs`` on CPU tensors: ``depth (M, P)`` / ``normal
    (M, P, 3)`` (or ``(P,)`` / ``(P, 3)``) -> costs of the same leading shape, in ``depth``'s dtype.
    ``active (M, P)`` bool: entries to compute (others are ``inf``)."""
    import torch

    _sync_threads()
    single = depth.dim() == 1
    if single:
        depth, normal = depth[None], normal[None]
    M, P = depth.shape
    yy, xx = _pixels(y, x)
    d = np.ascontiguousarray(depth.numpy().astype(np.float64))
    n = np.ascontiguousarray(normal.numpy().astype(np.float64))
    act = np.ones((M, P), np.bool_) if active is None else np.ascontiguousarray(active.numpy().astype(np.bool_))
    out = np.full((M, P), np.inf)
    if P:
        multiview_costs(*ki.common(), yy, xx, d, n, act, ki.cos_min_tri, ki.min_variance, ki.mean_norm, ki.top_k,
                        ki.cost_max, ki.shared, ki.regularizer, ki.geom_max_cost, out)
    res = torch.from_numpy(out).to(depth.dtype)
    return res[0] if single else res


def source_costs_details(ki: KernelInputs, y, x, depth, normal):
    """Numba version of ``patchmatch.source_costs(..., with_details=True)``: ``(costs, cos_tri, fb)``,
    each ``(S, P)`` in ``depth``'s dtype."""
    import torch

    _sync_threads()
    S, P = ki.S, int(depth.shape[0])
    yy, xx = _pixels(y, x)
    d = np.ascontiguousarray(depth.numpy().astype(np.float64))
    n = np.ascontiguousarray(normal.numpy().astype(np.float64)).reshape(P, 3)
    costs, cos_tri, fb = (np.empty((S, P)) for _ in range(3))
    if P:
        source_details(*ki.common(), yy, xx, d, n, ki.cos_min_tri, ki.min_variance, ki.mean_norm, costs, cos_tri, fb)
    return tuple(torch.from_numpy(a).to(depth.dtype) for a in (costs, cos_tri, fb))
