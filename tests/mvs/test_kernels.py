"""The numba CPU kernels (``lumimvs.mvs.kernels``) give the torch path's and the reference's costs."""

import dataclasses

import numpy as np
import pytest
import torch
from mvs_scenes import plane_scene

from lumimvs.errors import LumimvsError
from lumimvs.mvs import PatchMatchConfig, cost_torch, run_patchmatch
from lumimvs.mvs import kernels as kn
from lumimvs.mvs import patchmatch as pm
from lumimvs.mvs.reference import reference_multiview_cost, reference_source_cost


def _scene(rng, plane_rig, C, dtype, config, with_masks=True, with_depths=True):
    K, cams, W, H = plane_rig
    images = [torch.from_numpy(rng.uniform(0, 1, (C, H, W))).to(dtype) for _ in cams]
    masks = [torch.from_numpy(rng.uniform(size=(H, W)) > 0.25) for _ in cams] if with_masks else None
    depths = [torch.from_numpy(rng.uniform(480, 520, (H, W))).to(dtype) for _ in cams] if with_depths else None
    if depths is not None:
        for d in depths:
            d[rng.uniform(size=(H, W)) < 0.1] = 0  # sources without an estimate
    ctx = pm.PatchContext(images, K, cams, 0, [1, 2, 3, 4], config, masks=masks, source_depths=depths)
    rels = [pm.relative_pose(cams[0], cams[s]) for s in (1, 2, 3, 4)]
    return K, W, H, images, masks, depths, ctx, rels


def _hypotheses(rng, W, H, n, dtype):
    """Pixels incl. the image border, depths far outside the scene (projections leaving the source
    images) and normals incl. grazing and back-facing ones."""
    y = rng.integers(0, H, n)
    x = rng.integers(0, W, n)
    y[:4], x[:4] = [0, H - 1, 0, H - 1], [0, 0, W - 1, W - 1]
    d = rng.uniform(450, 550, n)
    d[::7] = rng.uniform(100, 2000, len(d[::7]))
    nn = rng.normal(size=(n, 3)) * 0.4 + np.array([0, 0, -1.0])
    nn[::5] = rng.normal(size=(len(nn[::5]), 3))  # anything, some facing away
    nn /= np.linalg.norm(nn, axis=1, keepdims=True)
    return (torch.from_numpy(y), torch.from_numpy(x), torch.from_numpy(d).to(dtype), torch.from_numpy(nn).to(dtype))


@pytest.mark.parametrize("C,dtype,tol,mean_sigma", [(4, torch.float32, 1e-5, 0.0), (3, torch.float32, 1e-5, 0.0),
                                                    (4, torch.float64, 1e-9, 0.0), (1, torch.float64, 1e-9, 0.0),
                                                    (4, torch.float64, 1e-9, 0.2),
                                                    # the mean term scales float32 rounding of the means by ~1 / sigma^2
                                                    (3, torch.float32, 1e-4, 0.2)])
def test_numba_source_costs_equal_torch_and_reference(rng, plane_rig, C, dtype, tol, mean_sigma):
    cfg = PatchMatchConfig(window_radius=3, depth_min=300, depth_max=700, mean_sigma=mean_sigma)
    K, W, H, images, masks, depths, ctx, rels = _scene(rng, plane_rig, C, dtype, cfg)
    y, x, d, nn = _hypotheses(rng, W, H, 60, dtype)
    c_t, ct_t, fb_t = cost_torch.source_costs(ctx, y, x, d, nn, with_details=True)
    c_n, ct_n, fb_n = kn.source_costs_details(ctx.backend.inputs, y, x, d, nn)
    assert c_n.dtype == dtype and c_n.shape == (4, 60)
    assert torch.allclose(c_n.double(), c_t.double(), atol=tol, rtol=0)
    assert torch.allclose(ct_n.double(), ct_t.double(), atol=tol, rtol=0)
    assert torch.equal(torch.isinf(fb_n), torch.isinf(fb_t))
    fin = torch.isfinite(fb_t)
    assert torch.allclose(fb_n[fin].double(), fb_t[fin].double(), atol=1e-3 if dtype == torch.float32 else 1e-9)
    # invalid projections, masks and missing source depths all occur, and so do valid costs
    assert (c_n == pm.MAX_COST).float().mean() > 0.1 and (c_n < (1.5 if mean_sigma == 0 else 2.0)).float().mean() > 0.3
    assert torch.isinf(fb_n).any() and fin.any()
    if mean_sigma > 0:  # the mean term is there: the costs exceed NCC's where the windows' means differ
        plain = kn.source_costs_details(pm.PatchContext(images, K, plane_rig[1], 0, [1, 2, 3, 4], PatchMatchConfig(
            window_radius=3, depth_min=300, depth_max=700, mean_sigma=0), masks=masks, source_depths=depths).backend.inputs, y, x, d, nn)[0]
        vis = c_n < pm.MAX_COST
        assert (c_n[vis] >= plain[vis] - tol).all() and (c_n[vis] - plain[vis]).mean() > 0.05
    ref = images[0].double().numpy()
    for q in range(60):
        for s in range(4):
            c, cos_tri, fb = reference_source_cost(ref, images[s + 1].double().numpy(), K, rels[s], int(y[q]), int(x[q]),
                                                   float(d[q]), nn[q].double().numpy(), cfg, masks[s + 1].numpy(),
                                                   depths[s + 1].double().numpy(), ctx.image_rms)
            assert abs(float(c_n[s, q]) - c) < tol, (q, s, float(c_n[s, q]), c)
            assert abs(float(ct_n[s, q]) - cos_tri) < tol
            assert np.isinf(fb) == bool(torch.isinf(fb_n[s, q]))


@pytest.mark.parametrize("geometric, top_k, truncation", [(False, 2, None), (True, 2, None), (False, 4, 0.3),
                                                          (True, 3, 0.5)])
def test_numba_multiview_costs(rng, plane_rig, geometric, top_k, truncation):
    cfg = PatchMatchConfig(window_radius=2, depth_min=300, depth_max=700, top_k_views=top_k, cost_truncation=truncation)
    K, W, H, images, masks, depths, ctx, rels = _scene(rng, plane_rig, 3, torch.float64, cfg,
                                                       with_depths=geometric)
    y, x, d, nn = _hypotheses(rng, W, H, 30, torch.float64)
    fast = kn.hypothesis_costs(ctx.backend.inputs, y, x, d, nn)
    ctx_t = pm.PatchContext([im for im in images], K, plane_rig[1], 0, [1, 2, 3, 4],
                        dataclasses.replace(cfg, backend="torch"),
                        masks=masks, source_depths=depths)
    assert ctx.backend.name == "numba" and ctx_t.backend.name == "torch"
    slow = pm.hypothesis_costs(ctx_t, y, x, d, nn)
    assert torch.allclose(fast, slow, atol=1e-9, rtol=0)
    if truncation is not None:  # the clamp changes some costs, and bounds the photometric part
        plain = kn.hypothesis_costs(pm.PatchContext([im for im in images], K, plane_rig[1], 0, [1, 2, 3, 4],
                                                dataclasses.replace(cfg, cost_truncation=None), masks=masks,
                                                source_depths=depths).backend.inputs, y, x, d, nn)
        assert (fast < plain - 1e-6).any() and (fast <= plain + 1e-12).all()
        if not geometric:
            assert (fast <= truncation + 1e-12).all()
    for q in range(30):
        r = reference_multiview_cost(images[0].numpy(), [im.numpy() for im in images[1:]], K, rels, int(y[q]),
                                     int(x[q]), float(d[q]), nn[q].numpy(), cfg,
                                     src_masks=[m.numpy() for m in masks[1:]],
                                     src_depths=None if depths is None else [dd.numpy() for dd in depths[1:]],
                                     image_rms=ctx.image_rms)
        assert abs(float(fast[q]) - r) < 1e-9, (q, float(fast[q]), r)
    # several hypotheses per pixel; inactive entries are skipped (inf)
    D, N = torch.stack([d, d * 1.01]), torch.stack([nn, nn])
    active = torch.ones(2, 30, dtype=torch.bool)
    active[1, ::3] = False
    both = kn.hypothesis_costs(ctx.backend.inputs, y, x, D, N, active)
    assert torch.allclose(both[0], fast) and torch.isinf(both[1, ::3]).all()
    assert torch.allclose(both[1][active[1]], pm.hypothesis_costs(ctx_t, y, x, D[1], N[1])[active[1]])


def test_backend_option():
    with pytest.raises(LumimvsError, match="backend"):
        PatchMatchConfig(backend="cuda")


def test_plane_both_backends():
    """The slanted plane of test_plane: both backends recover it alike (same random numbers)."""
    W, H = 64, 48
    K, cams, views = plane_scene((0.5, 0.2, 1.0), W, H)
    gt_d, gt_n = views[0][1], views[0][2]
    out = {}
    for backend in ("torch", "numba"):
        cfg = PatchMatchConfig(depth_min=300, depth_max=800, window_radius=3, filter=False, top_k_views=2, backend=backend)
        depth, nrm, cost = run_patchmatch([v[0] for v in views], K, cams, 0, [1, 2, 3, 4], cfg)
        rel = np.abs(depth.numpy() - gt_d) / gt_d
        ang = np.degrees(np.arccos(np.clip((nrm.numpy() * gt_n).sum(0), -1, 1)))
        assert (rel < 0.005).mean() > 0.95, (backend, (rel < 0.005).mean())
        assert (ang < 5).mean() > 0.95, (backend, (ang < 5).mean())
        out[backend] = depth.numpy(), cost.numpy()
    # the same random hypotheses are tried: the maps agree except where float rounding flipped a choice
    same = np.abs(out["numba"][0] - out["torch"][0]) <= 1e-4 * gt_d
    print("pixels with the same depth (1e-4 relative):", same.mean())
    assert same.mean() > 0.95, same.mean()
    dc = np.abs(out["numba"][1] - out["torch"][1])
    print("cost difference where the depths agree: median", np.median(dc[same]), "max", dc[same].max())
    assert np.median(dc[same]) < 1e-5 and dc[same].max() < 1e-2


def test_threading_layer_is_workqueue_when_the_renderer_runs_first():
    """numba fixes its threading layer at the first parallel launch: the demo renders (render
    kernels) before it reconstructs, so the choice must be made where both kernel modules see it."""
    import os
    import subprocess
    import sys

    code = (
        "import numpy as np, numba\n"
        "from lumimvs.rig import get_preset\n"
        "from lumimvs.render.lumitexel import render_lumitexels\n"
        "from lumimvs.render.points import SurfacePoints\n"
        "P = 64\n"
        "n = np.tile([0.0, 0, 1], (P, 1)); t = np.tile([1.0, 0, 0], (P, 1))\n"
        "pts = SurfacePoints(np.zeros((P, 3)), n, t, np.full(P, 0.5), np.full(P, 0.5), np.full(P, 0.2), np.full(P, 0.2))\n"
        "render_lumitexels(pts, get_preset('lightstage-lite'), 0.0)\n"
        "first = numba.threading_layer()\n"
        "import lumimvs.mvs.kernels\n"
        "print(first, numba.threading_layer())\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["workqueue", "workqueue"]
