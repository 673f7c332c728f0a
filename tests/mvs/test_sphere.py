"""A textured sphere seen by the 24 turntable views: PatchMatch (photometric + geometric +
filtering) then fusion, evaluated at a tau of one pixel footprint.

Images are 128 x 94 (the paper camera at 1/32 of its resolution, one pixel ~ 2.4 mm on the
object), the window radius is 2 and there are 4 iterations so that the test runs in ~40 s on
one core.
"""

import numpy as np
import pytest
import torch
from mvs_scenes import backproject, sphere_samples, visible_count

from lumimvs.evaluate import evaluate_points
from lumimvs.mvs import PatchMatchConfig, run_patchmatch_all
from lumimvs.mvs.fusion import fuse


@pytest.fixture(scope="module")
def reconstruction(turntable_sphere):
    s = turntable_sphere
    torch.set_num_threads(1)
    images = [v[0] for v in s["views"]]
    masks = [torch.from_numpy(v[3]) for v in s["views"]]
    cfg = PatchMatchConfig(window_radius=2, num_iterations=4)
    res = run_patchmatch_all(images, s["K"], s["cams"], cfg, masks=masks)
    return s, res


def test_sphere_depth_maps(reconstruction):
    s, res = reconstruction
    K, cams = s["K"], s["cams"]
    footprint = 480.0 / K[0, 0]  # mm per pixel at the sphere's distance
    gt, gt_n = sphere_samples(s["center"], s["radius"])
    vis = visible_count(gt, gt_n, cams) >= 2
    pts = np.concatenate([backproject(res[i].depth.numpy(), K, cams[i]) for i in range(24)])
    m = evaluate_points(pts, gt, footprint, gt_visible=vis)
    assert m["accuracy"] > 0.9 and m["completeness"] > 0.9, m
    # the geometric pass + filter keeps most of the object
    kept = np.mean([(res[i].depth > 0).sum().item() / s["views"][i][3].sum() for i in range(24)])
    assert kept > 0.8


def test_sphere_fused(reconstruction):
    s, res = reconstruction
    K, cams = s["K"], s["cams"]
    footprint = 480.0 / K[0, 0]
    pts = fuse([res[i].depth for i in range(24)], [res[i].normal for i in range(24)], K, cams)
    gt, gt_n = sphere_samples(s["center"], s["radius"])
    vis = visible_count(gt, gt_n, cams) >= 2
    m = evaluate_points(pts.xyz, gt, [footprint, 2 * footprint], gt_visible=vis)
    # fusion with COLMAP's 2-pixel reprojection radius merges ~2-pixel discs of every view into
    # one point, so the fused cloud has about one point per 2-3 pixel footprints: its completeness
    # is measured at 2 footprints.
    assert m["accuracy"][0] > 0.9, m
    assert m["completeness"][1] > 0.9, m
    assert np.all(pts.views >= 2)
    assert np.allclose(np.linalg.norm(pts.normal, axis=1), 1, atol=1e-6)
