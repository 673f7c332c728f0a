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

Backends (``PatchMatchConfig.backend``, ``lumimvs.mvs.backends``): the cost is computed either by
the batched torch code of ``lumimvs.mvs.cost_torch`` (any device) or, for CPU tensors (the default
``"auto"``), by the fused numba kernel of ``lumimvs.mvs.kernels`` (one pass per pixel and hypothesis: homography, bilinear samples and the
weighted sums of all sources, without the torch path's per-chunk temporaries). Everything else
(schedule, random numbers, selection) is this module's torch code, so both backends try the same
hypotheses and agree up to float rounding (the kernel accumulates in float64).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from lumimvs.errors import LumimvsError
from lumimvs.mvs.config import MAX_COST, PatchMatchConfig, PatchMatchResult
from lumimvs.mvs.context import PatchContext, image_rms, window_offsets
from lumimvs.mvs.geometry import depth_range_from_volume, relative_pose, select_source_views

__all__ = ["MAX_COST", "PatchContext", "PatchMatchConfig", "PatchMatchResult", "depth_range_from_volume", "evaluate_maps",
           "filter_maps", "hypothesis_costs", "image_rms", "propagate_step", "random_init", "refine_step",
           "relative_pose", "run_patchmatch", "run_patchmatch_all", "select_source_views", "window_offsets"]

_Context = PatchContext  # the name benchmarks/gpu_check.py imports

# ----------------------------------------------------------------------------------- steps
def hypothesis_costs(ctx: PatchContext, y, x, depth, normal, active=None) -> torch.Tensor:
    """Multi-view costs ``(M, P)`` of ``M`` hypotheses per pixel (``depth (M, P)``, ``normal (M, P, 3)``;
    ``(P,)`` / ``(P, 3)`` for one) by the context's backend; ``active (M, P)``: the entries needed
    (a backend may leave the others ``inf``). With ``view_selection = "pixel"`` hypothesis 0 is the
    pixel's current one and its k best sources serve every hypothesis."""
    return ctx.backend.hypothesis_costs(y, x, depth, normal, active)


_SKIP_UNCHANGED = True
"""Propagation tries only the neighbours whose plane changed in their last half-pass (the results
are the same; the tests compare both)."""


def checkerboard_pixels(ctx: PatchContext, color: int) -> tuple[torch.Tensor, torch.Tensor]:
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


def propagate_step(ctx: PatchContext, depth, normal, cost, color: int, changed: torch.Tensor | None = None) -> None:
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


def refine_step(ctx: PatchContext, depth, normal, cost, color: int, scale: float, gen) -> None:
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


def random_init(ctx: PatchContext, gen):
    H, W = ctx.H, ctx.W
    yy, xx = torch.meshgrid(torch.arange(H, device=ctx.device), torch.arange(W, device=ctx.device), indexing="ij")
    y, x = yy.reshape(-1), xx.reshape(-1)
    depth = ctx.dmin + (ctx.dmax - ctx.dmin) * torch.rand(H * W, generator=gen, device=ctx.device, dtype=ctx.dtype)
    normal = _random_normals(ctx, ctx.rays(y, x), gen)
    return depth.reshape(H, W), normal.T.reshape(3, H, W).contiguous()


def evaluate_maps(ctx: PatchContext, depth, normal) -> torch.Tensor:
    """Multi-view cost of every pixel's hypothesis (MAX_COST... where depth <= 0 or outside the mask)."""
    cost = torch.full((ctx.H, ctx.W), float(MAX_COST) * 10, dtype=ctx.dtype, device=ctx.device)
    sel = depth > 0
    if ctx.ref_mask is not None:
        sel &= ctx.ref_mask
    y, x = torch.nonzero(sel, as_tuple=True)
    cost[y, x] = hypothesis_costs(ctx, y, x, depth[y, x], normal[:, y, x].T)
    return cost


def filter_maps(ctx: PatchContext, depth, normal) -> torch.Tensor:
    """Boolean (H, W) map of pixels with at least ``filter_min_num_consistent`` consistent sources."""
    cfg = ctx.cfg
    keep = torch.zeros((ctx.H, ctx.W), dtype=torch.bool, device=ctx.device)
    sel = depth > 0
    if ctx.ref_mask is not None:
        sel &= ctx.ref_mask
    y, x = torch.nonzero(sel, as_tuple=True)
    n = ctx.backend.filter_chunk(y.numel())
    for i in range(0, y.numel(), n):
        yy, xx = y[i:i + n], x[i:i + n]
        c, ct, fb = ctx.backend.source_details(yy, xx, depth[yy, xx], normal[:, yy, xx].T)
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
        ctx = PatchContext(images, K, cams_from_object, ref_index, source_indices, config, masks, source_depths)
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
