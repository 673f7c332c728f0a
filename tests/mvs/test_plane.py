"""Textured planes (4 channels) are recovered: depth within 0.5 % and normals within 5 deg on > 95 %."""

import numpy as np
import pytest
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
