import numpy as np
import pytest
import torch

from lumimvs.mvs import cost_torch
from lumimvs.mvs import patchmatch as pm
from lumimvs.mvs.reference import (
    reference_multiview_cost,
    reference_propagation_step,
    reference_source_cost,
)


def _setup(rng, plane_rig, C, dtype, config):
    K, cams, W, H = plane_rig
    images = [torch.from_numpy(rng.uniform(0, 1, (C, H, W))).to(dtype) for _ in cams]
    ctx = pm.PatchContext(images, K, cams, 0, [1, 2, 3, 4], config)
    rels = [pm.relative_pose(cams[0], cams[s]) for s in (1, 2, 3, 4)]
    return K, cams, W, H, images, ctx, rels


def _random_hyp(rng, K, y, x, n):
    d = rng.uniform(450, 550, n)
    nn = rng.normal(size=(n, 3)) * 0.4 + np.array([0, 0, -1.0])
    nn /= np.linalg.norm(nn, axis=1, keepdims=True)
    return d, nn


@pytest.mark.parametrize("C,dtype,tol", [(1, torch.float64, 1e-9), (4, torch.float64, 1e-9), (3, torch.float32, 1e-5),
                                         (4, torch.float32, 1e-5)])
def test_fast_cost_equals_reference(rng, plane_rig, C, dtype, tol):
    cfg = pm.PatchMatchConfig(window_radius=3, window_step=1, depth_min=300, depth_max=700)
    K, _, W, H, images, ctx, rels = _setup(rng, plane_rig, C, dtype, cfg)
    n = 25
    y = rng.integers(0, H, n)
    x = rng.integers(0, W, n)
    d, nn = _random_hyp(rng, K, y, x, n)
    fast = cost_torch.source_costs(ctx, torch.from_numpy(y), torch.from_numpy(x), torch.from_numpy(d).to(dtype),
                           torch.from_numpy(nn).to(dtype)).double().numpy()
    ref_img = images[0].double().numpy()
    for q in range(n):
        for s in range(4):
            c, _, _ = reference_source_cost(ref_img, images[s + 1].double().numpy(), K, rels[s], int(y[q]), int(x[q]),
                                            float(d[q]), nn[q], cfg)
            assert abs(fast[s, q] - c) < tol, (q, s, fast[s, q], c)
    # the costs are not trivially saturated
    assert (fast < 1.5).mean() > 0.3


def test_window_step_and_sigma(rng, plane_rig):
    cfg = pm.PatchMatchConfig(window_radius=4, window_step=2, sigma_spatial=1.5, sigma_color=0.5,
                              depth_min=300, depth_max=700)
    K, _, _, _, images, ctx, rels = _setup(rng, plane_rig, 2, torch.float64, cfg)
    y, x = np.array([0, 10, 47]), np.array([0, 30, 63])
    d, nn = _random_hyp(rng, K, y, x, 3)
    fast = cost_torch.source_costs(ctx, torch.from_numpy(y), torch.from_numpy(x), torch.from_numpy(d),
                           torch.from_numpy(nn)).numpy()
    for q in range(3):
        for s in range(4):
            c, _, _ = reference_source_cost(images[0].numpy(), images[s + 1].numpy(), K, rels[s], int(y[q]), int(x[q]),
                                            float(d[q]), nn[q], cfg)
            assert abs(fast[s, q] - c) < 1e-9


@pytest.mark.slow
def test_multiview_and_geometric_cost(rng, plane_rig):
    cfg = pm.PatchMatchConfig(window_radius=2, depth_min=300, depth_max=700, top_k_views=2)
    K, cams, W, H = plane_rig
    images = [torch.from_numpy(rng.uniform(0, 1, (3, H, W))) for _ in cams]
    depths = [torch.from_numpy(rng.uniform(480, 520, (H, W))) for _ in cams]
    ctx = pm.PatchContext(images, K, cams, 0, [1, 2, 3, 4], cfg, source_depths=depths)
    rels = [pm.relative_pose(cams[0], cams[s]) for s in (1, 2, 3, 4)]
    y, x = rng.integers(5, H - 5, 10), rng.integers(5, W - 5, 10)
    d, nn = _random_hyp(rng, K, y, x, 10)
    fast = pm.hypothesis_costs(ctx, torch.from_numpy(y), torch.from_numpy(x), torch.from_numpy(d),
                               torch.from_numpy(nn)).numpy()
    for q in range(10):
        r = reference_multiview_cost(images[0].numpy(), [im.numpy() for im in images[1:]], K, rels, int(y[q]),
                                     int(x[q]), float(d[q]), nn[q], cfg, src_depths=[dd.numpy() for dd in depths[1:]])
        assert abs(fast[q] - r) < 1e-9, (q, fast, r)


@pytest.mark.parametrize("color", [0, 1])
@pytest.mark.parametrize("view_selection, backend", [("hypothesis", "auto"), ("pixel", "numba"), ("pixel", "torch")])
def test_propagation_step_equals_reference(rng, plane_rig, color, view_selection, backend):
    cfg = pm.PatchMatchConfig(window_radius=2, depth_min=400, depth_max=600, propagation_distances=(1, 3),
                              view_selection=view_selection, top_k_views=2, backend=backend)
    K, cams, W, H = plane_rig
    W, H = 20, 14
    K = K.copy()
    K[0, 2], K[1, 2] = (W - 1) / 2, (H - 1) / 2
    images = [torch.from_numpy(rng.uniform(0, 1, (4, H, W))) for _ in cams]
    mask = torch.from_numpy(rng.uniform(size=(H, W)) > 0.1)
    masks = [mask] + [torch.ones(H, W, dtype=torch.bool)] * 4
    ctx = pm.PatchContext(images, K, cams, 0, [1, 2, 3, 4], cfg, masks=masks)
    gen = torch.Generator().manual_seed(3)
    depth, normal = pm.random_init(ctx, gen)
    depth[0, 3] = 0  # a neighbour without a hypothesis
    cost = pm.evaluate_maps(ctx, depth, normal)
    before = depth.clone()
    rels = [pm.relative_pose(cams[0], cams[s]) for s in (1, 2, 3, 4)]
    rd, rn, rc = reference_propagation_step(images[0].numpy(), [im.numpy() for im in images[1:]], K, rels,
                                            depth.numpy(), normal.numpy(), cost.numpy(), color, cfg, 400, 600,
                                            mask=mask.numpy(), image_rms=ctx.image_rms)
    pm.propagate_step(ctx, depth, normal, cost, color)
    assert np.allclose(cost.numpy(), rc, atol=1e-9)
    assert np.allclose(depth.numpy(), rd, atol=1e-9)
    assert np.allclose(normal.numpy(), rn, atol=1e-9)
    assert (depth != before).sum() > 5  # the step did something


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_mean_term_sees_what_ncc_cannot(backend):
    """A fronto-parallel plane whose two channels are linear ramps in X, the same in both views: a
    window shifted along the ramp is an affine copy, so NCC scores every depth as perfect; the
    window-mean term gives the true depth the lowest cost."""
    W, H, f, z, base = 64, 48, 400.0, 500.0, 20.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    cams = [np.eye(4), np.eye(4)]
    cams[1][0, 3] = -base  # the source camera sits 20 mm along +x

    def ramp(cx):  # the plane point's X seen by pixel columns of a camera at x = cx
        X = cx + (np.arange(W) - K[0, 2]) / f * z
        chans = [0.01 * X + 0.5, -0.02 * X + 0.3]
        return torch.from_numpy(np.stack([np.broadcast_to(c, (H, W)) for c in chans]).copy())

    images = [ramp(0.0), ramp(base)]
    y, x = torch.tensor([24, 24, 24]), torch.tensor([31, 31, 31])
    depth = torch.tensor([400.0, z, 700.0], dtype=torch.float64)
    normal = torch.tensor([[0, 0, -1.0]] * 3, dtype=torch.float64)
    costs = {}
    for sigma in (0.0, 0.5):
        cfg = pm.PatchMatchConfig(depth_min=300, depth_max=800, mean_sigma=sigma, backend=backend)
        costs[sigma] = pm.hypothesis_costs(pm.PatchContext(images, K, cams, 0, [1], cfg), y, x, depth, normal)
    assert torch.all(costs[0.0].abs() < 1e-6), costs[0.0]  # NCC: blind
    c = costs[0.5]
    assert c[1] < 1e-6 and c[0] > 0.03 and c[2] > 0.03, c
