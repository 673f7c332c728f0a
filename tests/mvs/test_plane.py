"""Textured planes (4 channels) are recovered: depth within 0.5 % and normals within 5 deg on > 95 %."""

import numpy as np
import pytest
import torch
from mvs_scenes import plane_scene

from lumimvs.mvs import PatchMatchConfig, run_patchmatch


@pytest.mark.parametrize("normal", [(0.0, 0.0, 1.0), (0.5, 0.2, 1.0)], ids=["fronto-parallel", "slanted"])
def test_plane_recovered(normal):
    W, H = 64, 48
    K, cams, views = plane_scene(normal, W, H)
    # 4 sources, some of which leave the image near its border: the best 2 (the default of 6 sources is 3)
    cfg = PatchMatchConfig(depth_min=300, depth_max=800, window_radius=3, filter=False, top_k_views=2)
    depth, nrm, cost = run_patchmatch([v[0] for v in views], K, cams, 0, [1, 2, 3, 4], cfg)
    gt_d, gt_n = views[0][1], views[0][2]
    rel = np.abs(depth.numpy() - gt_d) / gt_d
    ang = np.degrees(np.arccos(np.clip((nrm.numpy() * gt_n).sum(0), -1, 1)))
    assert depth.shape == (H, W) and nrm.shape == (3, H, W) and cost.shape == (H, W)
    assert (rel < 0.005).mean() > 0.95, (rel < 0.005).mean()
    assert (ang < 5).mean() > 0.95, (ang < 5).mean()
    assert np.median(cost.numpy()) < 0.5


def test_geometric_pass_runs_its_own_number_of_iterations():
    W, H = 48, 32
    K, cams, views = plane_scene((0.0, 0.0, 1.0), W, H)
    images = [v[0] for v in views]
    cfg = PatchMatchConfig(depth_min=300, depth_max=800, window_radius=2, filter=False, top_k_views=2, num_iterations=1)
    photo = {v: run_patchmatch(images, K, cams, v, [s for s in range(5) if s != v], cfg) for v in range(5)}
    depths = [photo[v].depth for v in range(5)]
    init = (photo[0].depth, photo[0].normal)
    # 0 geometric iterations: the photometric maps come back untouched (re-scored only)
    none = run_patchmatch(images, K, cams, 0, [1, 2, 3, 4], PatchMatchConfig(**{**cfg.to_dict(), "geom_num_iterations": 0}),
                          init=init, source_depths=depths)
    np.testing.assert_array_equal(none.depth.numpy(), photo[0].depth.numpy())
    # ... while the default (num_iterations) and an explicit 3 move hypotheses and only lower the cost
    for n in (None, 3):
        r = run_patchmatch(images, K, cams, 0, [1, 2, 3, 4], PatchMatchConfig(**{**cfg.to_dict(), "geom_num_iterations": n}),
                           init=init, source_depths=depths)
        assert not np.array_equal(r.depth.numpy(), photo[0].depth.numpy())
        assert (r.cost <= none.cost + 1e-6).all()


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_skipping_unchanged_neighbours_changes_nothing(monkeypatch, backend):
    import lumimvs.mvs.patchmatch as pm

    W, H = 40, 30
    K, cams, views = plane_scene((0.3, -0.2, 1.0), W, H)
    images = [v[0] for v in views]
    cfg = PatchMatchConfig(depth_min=300, depth_max=800, window_radius=2, top_k_views=2, num_iterations=3, backend=backend)
    runs = []
    for skip in (True, False):
        monkeypatch.setattr(pm, "_SKIP_UNCHANGED", skip)
        photo = [run_patchmatch(images, K, cams, v, [s for s in range(5) if s != v], cfg, apply_filter=False) for v in range(5)]
        geo = run_patchmatch(images, K, cams, 0, [1, 2, 3, 4], cfg, init=(photo[0].depth, photo[0].normal),
                             source_depths=[r.depth for r in photo])
        runs.append([photo[0].depth, photo[0].normal, photo[0].cost, geo.depth, geo.normal, geo.cost])
    for a, b in zip(*runs):
        assert torch.equal(a, b)
