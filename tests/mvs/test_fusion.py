"""Fusion of ground-truth depth / normal maps, and agreement with pycolmap.stereo_fusion."""

import numpy as np
import pytest
from mvs_scenes import Texture, look_at, plane_intersector, render

from lumimvs.errors import LumimvsError
from lumimvs.evaluate import evaluate_points
from lumimvs.io.ply import read_points_ply, write_points_ply
from lumimvs.mvs.fusion import FusionConfig, fuse


def _gt_maps(views):
    return [v[1].astype(np.float32) for v in views], [v[2].astype(np.float32) for v in views]


def test_fused_plane_points_on_surface(tmp_path):
    W, H = 64, 48
    K = np.array([[100.0, 0, (W - 1) / 2], [0, 100.0, (H - 1) / 2], [0, 0, 1]])
    target = np.array([0.0, 0.0, 500.0])
    cams = [look_at(np.array(e, float), target) for e in [(0, 0, 0), (-90, 0, 0), (90, 0, 0), (0, -90, 0), (0, 90, 0)]]
    n = np.array([0.3, -0.2, 1.0])
    n /= np.linalg.norm(n)
    tex = Texture(np.random.default_rng(1), 3)
    views = [render(K, c, W, H, plane_intersector(n, n @ target), tex) for c in cams]
    depths, normals = _gt_maps(views)
    colors = [np.moveaxis(v[0].numpy(), 0, -1) for v in views]
    pts = fuse(depths, normals, K, cams, colors=colors)
    assert len(pts) > 100
    footprint = 500.0 / K[0, 0]
    dist = np.abs(pts.xyz @ n - n @ target)
    assert dist.max() < 0.1 * footprint  # every point on the surface at 0.1 px footprint
    assert np.all(np.degrees(np.arccos(np.clip(np.abs(pts.normal @ n), 0, 1))) < 1.0)
    assert np.all(pts.views >= 2) and pts.color.dtype == np.uint8
    # PLY round trip with the views count
    path = write_points_ply(tmp_path / "p.ply", pts.xyz, pts.normal, pts.color, pts.views)
    xyz, nrm = read_points_ply(path)
    assert np.allclose(xyz, pts.xyz, atol=1e-3) and np.allclose(nrm, pts.normal, atol=1e-6)


def test_fused_sphere_on_surface(turntable_sphere):
    s = turntable_sphere
    depths, normals = _gt_maps(s["views"])
    pts = fuse(depths, normals, s["K"], s["cams"])
    footprint = 480.0 / s["K"][0, 0]
    r = np.abs(np.linalg.norm(pts.xyz - s["center"], axis=1) - s["radius"])
    # a fused point is the mean of a ~2 px disc of the curved surface: inside by the disc's sagitta
    assert r.max() < 0.1 * footprint  # every point on the surface at 0.1 px footprint
    assert np.median(r) < 0.05 * footprint
    assert np.all(pts.views >= 2)


def test_agrees_with_pycolmap(turntable_sphere, tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    from mvs_scenes import sphere_samples

    from lumimvs.io.colmap import write_dense_workspace

    s = turntable_sphere
    depths, normals = _gt_maps(s["views"])
    colors = [(np.moveaxis(v[0].numpy()[:3], 0, -1) * 255).astype(np.uint8) for v in s["views"]]
    sparse, _ = sphere_samples(s["center"], s["radius"], 500)  # shared points: COLMAP's view overlap
    ws = write_dense_workspace(tmp_path / "ws", s["K"], s["cams"], depths, normals, colors, sparse)
    opts = pycolmap.StereoFusionOptions()
    opts.num_threads = 1
    pycolmap.stereo_fusion(str(ws / "fused.ply"), str(ws), options=opts, output_type="ply")
    ref, _ = read_points_ply(ws / "fused.ply")
    mine = fuse(depths, normals, s["K"], s["cams"], colors=colors)
    assert abs(len(mine) - len(ref)) <= 0.1 * len(ref), (len(mine), len(ref))
    # both lie on the surface equally well
    r_mine = np.abs(np.linalg.norm(mine.xyz - s["center"], axis=1) - s["radius"])
    r_ref = np.abs(np.linalg.norm(ref - s["center"], axis=1) - s["radius"])
    assert abs(np.median(r_mine) - np.median(r_ref)) < 0.02
    # and cover it alike (clusters differ in detail: COLMAP visits the views in another order)
    footprint = 480.0 / s["K"][0, 0]
    m = evaluate_points(mine.xyz, ref, 2 * footprint)
    assert m["accuracy"] > 0.95 and m["completeness"] > 0.95, m


def test_fusion_bad_inputs():
    K = np.eye(3)
    d = np.ones((4, 5), np.float32)
    n = np.zeros((3, 4, 5), np.float32)
    with pytest.raises(LumimvsError, match="depth map 1 has shape"):
        fuse([d, np.ones((4, 6))], [n, n], K, [np.eye(4)] * 2)
    with pytest.raises(LumimvsError, match="cameras"):
        fuse([d, d], [n, n], K, [np.eye(4)])
    with pytest.raises(LumimvsError, match="normal map 0"):
        fuse([d], [np.zeros((4, 5, 3))], K, [np.eye(4)])
    empty = fuse([np.zeros((4, 5))], [n], K, [np.eye(4)], config=FusionConfig())
    assert len(empty) == 0
