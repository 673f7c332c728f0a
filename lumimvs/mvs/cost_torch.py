"""The PatchMatch cost in batched torch operations (any device): the reference window statistics,
the per-source cost of plane hypotheses through their homographies, and the top-k multi-view
mean; ``TorchBackend`` serves it to the schedule (``lumimvs.mvs.backends``)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from lumimvs.mvs.backends import CostBackend
from lumimvs.mvs.config import MAX_COST
from lumimvs.mvs.context import PatchContext, project


def ref_stats(ctx: PatchContext, y: torch.Tensor, x: torch.Tensor):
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


def source_costs(ctx: PatchContext, y: torch.Tensor, x: torch.Tensor, depth: torch.Tensor, normal: torch.Tensor,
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
    up, vp, zp = project(ctx.K, Yp)  # (S, Q)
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
        fb = torch.stack([forward_backward(ctx, s, up[s], vp[s], valid[s], x, y) for s in range(ctx.S)])
    else:
        fb = torch.full_like(costs, float("inf"))
    return costs, cos_tri, fb


def forward_backward(ctx: PatchContext, s: int, up, vp, valid, x, y) -> torch.Tensor:
    H, W = ctx.H, ctx.W
    ui = up.round().clamp(0, W - 1).long()
    vi = vp.round().clamp(0, H - 1).long()
    ds = ctx.src_depths[s][vi, ui]
    ok = valid & (ds > 0)
    Xs = ds[:, None] * ctx.rays(vp, up)  # source camera frame (shared K)
    Xr = (Xs - ctx.t[s][None]) @ ctx.R[s]  # R^T (Xs - t)
    ub, vb, zb = project(ctx.K, Xr)
    err = torch.sqrt((ub - x.to(ctx.dtype)) ** 2 + (vb - y.to(ctx.dtype)) ** 2)
    ok &= zb > 0
    return torch.where(ok, err, torch.full_like(err, float("inf")))


def aggregate_costs(ctx: PatchContext, costs: torch.Tensor, fb: torch.Tensor | None,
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


def hypothesis_costs(ctx: PatchContext, y, x, depth, normal, active=None) -> torch.Tensor:
    """Multi-view costs ``(M, P)`` of ``M`` hypotheses per pixel (``depth (M, P)``, ``normal (M, P, 3)``;
    ``(P,)`` / ``(P, 3)`` for one), in pixel chunks of ``chunk_size`` sharing the reference statistics.

    ``active (M, P)`` (optional): only these entries are needed; this backend computes everything
    (the numba backend skips the others). With ``view_selection =
    "pixel"`` hypothesis 0 is the pixel's current one and its k best sources serve every hypothesis."""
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


class TorchBackend(CostBackend):
    """The batched torch cost, on the context's device (any)."""

    name = "torch"

    def hypothesis_costs(self, y, x, depth, normal, active=None):
        return hypothesis_costs(self.ctx, y, x, depth, normal, active)

    def source_details(self, y, x, depth, normal):
        return source_costs(self.ctx, y, x, depth, normal, with_details=True)

    def filter_chunk(self, n: int) -> int:
        return max(1, self.ctx.cfg.chunk_size)
