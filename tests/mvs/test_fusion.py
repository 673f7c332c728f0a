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


@pytest.fixture(scope="module")
def jittered_sphere():
    """The textured sphere seen by 24 turntable views at irregular angles (no two pairs of views at
    the same angle, so the ranking of overlapping views has no ties)."""
    from mvs_scenes import sphere_intersector

    from lumimvs.rig import get_preset
    from lumimvs.rig.turntable import rotation_z

    cam = get_preset("lightstage-paper", scale=0.125).camera.scaled(0.25)
    angles = np.radians(np.arange(24) * 15.0 + np.random.default_rng(5).uniform(-4, 4, 24))
    cams = []
    for a in angles:
        T = np.eye(4)
        T[:3, :3] = rotation_z(a)
        cams.append(cam.cam_from_world @ T)
    tex = Texture(np.random.default_rng(0), 3, period=(15, 40))
    center, radius = np.array([0.0, 0.0, 45.0]), 50.0
    views = [render(cam.K, T, cam.width, cam.height, sphere_intersector(center, radius), tex) for T in cams]
    return {"K": cam.K, "cams": cams, "views": views, "center": center, "radius": radius}


def test_kernel_equals_reference(jittered_sphere):
    from lumimvs.mvs.fusion import fuse_reference

    s = jittered_sphere
    depths, normals = _gt_maps(s["views"][:8])
    # perturbed maps, so that the depth, reprojection and normal tests all reject some pixels
    rng = np.random.default_rng(3)
    depths = [d * (1 + 0.01 * rng.standard_normal(d.shape)).astype(np.float32) for d in depths]
    normals = [n + 0.1 * rng.standard_normal(n.shape).astype(np.float32) for n in normals]
    normals = [n / np.linalg.norm(n, axis=0, keepdims=True) for n in normals]
    colors = [(np.moveaxis(v[0].numpy(), 0, -1) * 255).astype(np.uint8) for v in s["views"][:8]]
    for stat in ("mean", "median"):
        cfg = FusionConfig(statistic=stat, max_traversal_depth=6)
        fast = fuse(depths, normals, s["K"], s["cams"][:8], colors, cfg)
        slow = fuse_reference(depths, normals, s["K"], s["cams"][:8], colors, cfg)
        assert 50 < len(fast) == len(slow)
        assert np.allclose(fast.xyz, slow.xyz, atol=1e-9) and np.allclose(fast.normal, slow.normal, atol=1e-9)
        assert np.array_equal(fast.color, slow.color) and np.array_equal(fast.views, slow.views)


def test_agrees_with_pycolmap(jittered_sphere, tmp_path):
    """COLMAP's algorithm on the same maps: the same points (count within 10 %, positions within 0.1 mm)."""
    pycolmap = pytest.importorskip("pycolmap")
    from scipy.spatial import cKDTree

    from lumimvs.io.colmap import write_dense_workspace
    from lumimvs.mvs.patchmatch import select_source_views

    s = jittered_sphere
    depths, normals = _gt_maps(s["views"])
    colors = [(np.moveaxis(v[0].numpy(), 0, -1) * 255).astype(np.uint8) for v in s["views"]]
    # COLMAP ranks the overlapping views by their number of shared sparse points: give every pair of
    # views a number of shared points that decreases with the angle between their optical axes, so
    # that COLMAP's ranking is lumimvs' default one, without ties
    axes = np.stack([np.linalg.inv(T)[:3, :3] @ [0, 0, 1.0] for T in s["cams"]])
    ang = np.degrees(np.arccos(np.clip(axes @ axes.T, -1, 1)))
    pairs = sorted(((i, j) for i in range(24) for j in range(i + 1, 24)), key=lambda p: -ang[p])
    pairs = [(i, j, rank + 1) for rank, (i, j) in enumerate(pairs)]  # all counts distinct
    sparse = np.tile(s["center"], (sum(c for *_, c in pairs), 1))
    vis = np.zeros((len(sparse), 24), bool)
    k = 0
    for i, j, c in pairs:
        vis[k:k + c, [i, j]] = True
        k += c
    shared = vis.T.astype(int) @ vis.astype(int)
    overlap = [[int(k) for k in np.argsort(-shared[i], kind="stable") if k != i] for i in range(24)]
    assert overlap == [select_source_views(s["cams"], i, 50, 0.0) for i in range(24)]
    assert all(len(set(shared[i][overlap[i]].tolist())) == 23 for i in range(24))
    ws = write_dense_workspace(tmp_path / "ws", s["K"], s["cams"], depths, normals, colors, sparse,
                               sparse_visibility=vis)
    cfg = FusionConfig(statistic="median", max_reproj_error=2.0, min_num_pixels=5)  # COLMAP's defaults
    opts = pycolmap.StereoFusionOptions()
    opts.num_threads = 1
    for name in ("min_num_pixels", "max_num_pixels", "max_traversal_depth", "max_reproj_error", "max_depth_error",
                 "max_normal_error", "check_num_images"):
        setattr(opts, name, getattr(cfg, name))
    pycolmap.stereo_fusion(str(ws / "fused.ply"), str(ws), options=opts, output_type="ply")
    ref, _ = read_points_ply(ws / "fused.ply")
    mine = fuse(depths, normals, s["K"], s["cams"], colors=colors, config=cfg)
    assert abs(len(mine) - len(ref)) <= 0.1 * len(ref), (len(mine), len(ref))
    # The traversal is chaotic: a decision at a threshold that flips under float rounding changes the
    # clusters after it (a 1e-7 relative perturbation of our own depths moves ~20 % of our points by
    # more than 0.1 mm), and COLMAP computes in float32. Measured: ~52 % of the points coincide within
    # 0.1 mm, against ~15 % for a breadth-first traversal and ~2 % for mean positions.
    d, _ = cKDTree(ref).query(mine.xyz)
    assert np.mean(d < 0.1) > 0.4, np.mean(d < 0.1)
    # and both clouds lie on the surface alike: radial error quantiles within 0.1 mm
    r_mine = np.abs(np.linalg.norm(mine.xyz - s["center"], axis=1) - s["radius"])
    r_ref = np.abs(np.linalg.norm(ref - s["center"], axis=1) - s["radius"])
    for q in (50, 90, 99):
        assert abs(np.percentile(r_mine, q) - np.percentile(r_ref, q)) < 0.1, q
    footprint = 480.0 / s["K"][0, 0]
    m = evaluate_points(mine.xyz, ref, 2 * footprint)  # the same coverage, at the points' spacing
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
