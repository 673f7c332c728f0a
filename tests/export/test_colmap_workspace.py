"""``lumimvs export colmap``: the workspace as pycolmap / COLMAP read it."""

import json
import shutil

import numpy as np
import pytest
from helpers import gt_surface
from scipy.spatial import cKDTree

from lumimvs.cli import main
from lumimvs.export.colmap_workspace import point_visibility
from lumimvs.export.source import load_reconstruction
from lumimvs.io.colmap import read_points_visibility, write_dense_workspace
from lumimvs.io.ply import read_points_ply
from lumimvs.mvs.fusion import FusionConfig, fuse

pytestmark = pytest.mark.slow  # reconstructs the shared small capture (small_rec) and runs pycolmap

pycolmap = pytest.importorskip("pycolmap")


@pytest.fixture(scope="module")
def workspace(small_rec, tmp_path_factory):
    cap, rec = small_rec
    ws = tmp_path_factory.mktemp("ws") / "WS"
    assert main(["export", "colmap", str(rec), "--out", str(ws)]) == 0
    return ws


def _read_colmap_array(path):
    """COLMAP's own reader (scripts/python/read_write_dense.py), written out here: the header, then
    float32 in column-major (width, height, channels) order."""
    with open(path, "rb") as f:
        W, H, C = np.genfromtxt(f, delimiter="&", max_rows=1, usecols=(0, 1, 2), dtype=int)
        f.seek(0)
        n_amp, byte = 0, f.read(1)
        while True:
            if byte == b"&":
                n_amp += 1
                if n_amp == 3:
                    break
            byte = f.read(1)
        a = np.fromfile(f, np.float32)
    return np.transpose(a.reshape((W, H, C), order="F"), (1, 0, 2)).squeeze()


def _fusion_options(cfg: FusionConfig):
    opts = pycolmap.StereoFusionOptions()
    opts.num_threads = 1
    for name in ("min_num_pixels", "max_num_pixels", "max_traversal_depth", "max_reproj_error", "max_depth_error",
                 "max_normal_error", "check_num_images"):
        setattr(opts, name, getattr(cfg, name))
    return opts


def _colmap_overlap(sparse, n):
    """COLMAP's ranking of overlapping views: by the number of shared sparse points."""
    shared = np.zeros((n, n), int)
    for p in sparse.points3D.values():
        ids = [e.image_id - 1 for e in p.track.elements]
        for a in ids:
            for b in ids:
                shared[a, b] += a != b
    return [[int(k) for k in np.argsort(-shared[i], kind="stable") if k != i and shared[i, k] > 0] for i in range(n)]


def test_layout_and_sparse_model(small_rec, workspace):
    cap, rec = small_rec
    r = load_reconstruction(rec)
    for f in ("images/00.png", "sparse/cameras.txt", "sparse/images.txt", "sparse/points3D.txt",
              "stereo/depth_maps/11.png.geometric.bin", "stereo/normal_maps/11.png.geometric.bin", "stereo/patch-match.cfg",
              "stereo/fusion.cfg", "fused.ply", "fused.ply.vis", "lumimvs-export.json"):
        assert (workspace / f).is_file(), f
    assert not [p for p in workspace.parent.iterdir() if p.name.startswith(".")]  # no temporary folder left
    model = pycolmap.Reconstruction(str(workspace / "sparse"))
    assert model.num_reg_images() == 12 and model.num_cameras() == 1
    cam = model.cameras[1]
    assert (cam.width, cam.height) == (cap_w := r.capture.image.width, r.capture.image.height)
    K = r.K
    assert np.allclose(cam.calibration_matrix(), K, atol=1e-12)  # lumimvs' K, unchanged (dense convention)
    for v, T in enumerate(r.cams):
        img = model.find_image_with_name(f"{v:02d}.png")
        assert img.image_id == v + 1
        assert np.allclose(img.cam_from_world().matrix(), T[:3], atol=1e-9)
    xyz, _ = read_points_ply(rec / "points.ply")
    tree = cKDTree(xyz)
    worst, n_obs = 0.0, 0
    for p in model.points3D.values():
        assert tree.query(p.xyz)[0] < 1e-6                       # the fused points themselves
        for e in p.track.elements:
            img = model.image(e.image_id)
            uv_colmap = cam.img_from_cam(img.cam_from_world() * p.xyz)
            T = r.cams[e.image_id - 1]
            y = K @ (T[:3, :3] @ p.xyz + T[:3, 3])
            worst = max(worst, float(np.abs(uv_colmap - y[:2] / y[2]).max()))
            assert np.allclose(img.points2D[e.point2D_idx].xy, uv_colmap, atol=1e-6)
            n_obs += 1
    assert n_obs > 2 * len(model.points3D) > 1000 and worst < 1e-3, (n_obs, worst)
    # and our projection is the rig camera's (world frame, the object turned by the view's angle)
    from lumimvs.rig.turntable import rotation_z

    p = next(iter(model.points3D.values())).xyz
    uv_rig, _ = r.capture.rig.camera.project(rotation_z(r.capture.theta(3)) @ p)
    assert np.allclose(cam.img_from_cam(model.image(4).cam_from_world() * p), uv_rig, atol=1e-6)
    assert cap_w == 123
    pm = (workspace / "stereo" / "patch-match.cfg").read_text().splitlines()
    assert pm[0] == "00.png" and pm[1].split(", ") == ["01.png", "11.png", "02.png", "10.png", "03.png", "09.png"]
    assert (workspace / "stereo" / "fusion.cfg").read_text().split() == [f"{v:02d}.png" for v in range(12)]
    meta = json.loads((workspace / "lumimvs-export.json").read_text())
    assert meta["maps"] == "geometric" and meta["points"] == len(xyz)


def test_maps_round_trip_bit_exact(small_rec, workspace):
    r = load_reconstruction(small_rec[1])
    for v in range(r.num_views):
        d = _read_colmap_array(workspace / "stereo" / "depth_maps" / f"{v:02d}.png.geometric.bin")
        n = _read_colmap_array(workspace / "stereo" / "normal_maps" / f"{v:02d}.png.geometric.bin")
        assert d.dtype == np.float32 and d.tobytes() == r.depth(v).tobytes()
        assert n.tobytes() == np.ascontiguousarray(np.moveaxis(r.normal(v), 0, -1)).tobytes()
    vis = read_points_visibility(workspace / "fused.ply.vis")
    xyz, nrm = read_points_ply(workspace / "fused.ply")
    pxyz, pn = read_points_ply(small_rec[1] / "points.ply")
    assert np.array_equal(xyz, pxyz) and np.array_equal(nrm, pn) and len(vis) == len(xyz)
    mine = point_visibility(pxyz, r.K, r.cams, [r.depth(v) for v in range(12)])
    assert all(np.array_equal(np.nonzero(m)[0], v) for m, v in zip(mine, vis))
    assert np.mean([len(v) >= 2 for v in vis]) > 0.95


def test_pycolmap_fusion_of_the_workspace(small_rec, workspace, tmp_path):
    """COLMAP's fusion on the exported workspace gives lumimvs' cloud."""
    cap, rec = small_rec
    r = load_reconstruction(rec)
    cfg = FusionConfig(**r.config["fusion"])
    out = tmp_path / "colmap.ply"
    pycolmap.stereo_fusion(str(out), str(workspace), options=_fusion_options(cfg), output_type="ply")
    ref, _ = read_points_ply(out)
    # the same algorithm on the same maps with COLMAP's ranking of views and statistic (median): the same points
    depths, normals = [r.depth(v) for v in range(12)], [r.normal(v) for v in range(12)]
    overlap = _colmap_overlap(pycolmap.Reconstruction(str(workspace / "sparse")), 12)
    same = fuse(depths, normals, r.K, r.cams, config=FusionConfig(**{**r.config["fusion"], "statistic": "median"}),
                overlap=overlap)
    assert abs(len(same) - len(ref)) <= 0.01 * len(ref)
    d, _ = cKDTree(same.xyz).query(ref)
    assert np.median(d) < 0.1 and np.mean(d < 0.1) > 0.9, (np.median(d), np.mean(d < 0.1))
    # points.ply itself (lumimvs' mean statistic): on the surface as COLMAP's, median error within 0.1 mm
    ours, _ = read_points_ply(rec / "points.ply")
    gt = gt_surface(cap)
    e_ref, e_ours = np.median(gt.query(ref)[0]), np.median(gt.query(ours)[0])
    print(f"same maps: {len(same)} vs COLMAP {len(ref)} points, median {np.median(d):.2e} mm; "
          f"points.ply {len(ours)}: median distance to COLMAP's {np.median(cKDTree(ours).query(ref)[0]):.3f} mm; "
          f"median error to the surface COLMAP {e_ref:.3f} / ours {e_ours:.3f} mm")
    assert abs(e_ref - e_ours) < 0.1 and abs(len(ours) - len(ref)) <= 0.05 * len(ref), (e_ref, e_ours, len(ours), len(ref))
    # COLMAP's own fused.ply.vis is read by our reader and names views that see its points
    vis = read_points_visibility(str(out) + ".vis")
    assert len(vis) == len(ref)
    seen = point_visibility(ref, r.K, r.cams, depths)
    listed = sum(len(v) for v in vis)
    agree = sum(int(seen[p, v].sum()) for p, v in enumerate(vis))
    assert agree > 0.9 * listed, (agree, listed)


def test_pixel_centre_rule_against_pycolmap(small_rec, tmp_path):
    """Ground-truth depth maps (centre ray of each pixel at K^-1 (u, v, 1)) fused by COLMAP: with K
    unchanged the points lie on the surface; with COLMAP's sparse convention (cx, cy + 0.5) they do not."""
    cap, rec = small_rec
    r = load_reconstruction(rec)
    depths, normals = [], []
    for v, T in enumerate(r.cams):
        d = np.load(cap / "gt" / "views" / f"{v:02d}" / "depth.npy").astype(np.float32)
        n_obj = np.load(cap / "gt" / "views" / f"{v:02d}" / "normal.npy")
        n_cam = (n_obj @ T[:3, :3].T).astype(np.float32)
        n_cam[d <= 0] = 0
        depths.append(d)
        normals.append(np.ascontiguousarray(np.moveaxis(n_cam, -1, 0)))
    pts, _ = read_points_ply(rec / "points.ply")
    gt = gt_surface(cap)
    errors = {}
    for shift in (0.0, 0.5):
        K = r.K.copy()
        K[:2, 2] += shift
        ws = write_dense_workspace(tmp_path / f"ws{shift}", K, r.cams, depths, normals, sparse_points=pts)
        opts = _fusion_options(FusionConfig(**r.config["fusion"]))
        pycolmap.stereo_fusion(str(ws / "fused.ply"), str(ws), options=opts, output_type="ply")
        errors[shift] = float(np.median(gt.query(read_points_ply(ws / "fused.ply")[0])[0]))
    footprint = 500.0 / r.K[0, 0]  # mm per pixel at the object
    print(f"median distance to the surface: K unchanged {errors[0.0]:.4f} mm, cx, cy + 0.5 {errors[0.5]:.4f} mm "
          f"(a pixel: {footprint:.2f} mm)")
    assert errors[0.0] < 0.05 * footprint < errors[0.5], (errors, footprint)


def test_errors(small_rec, tmp_path, capsys):
    cap, rec = small_rec
    out = tmp_path / "ws"
    assert main(["export", "colmap", str(tmp_path / "none"), "--out", str(out)]) == 2
    assert "none: no such reconstruction folder" in capsys.readouterr().err
    bad = tmp_path / "rec"
    shutil.copytree(rec, bad, ignore=shutil.ignore_patterns("points.ply"))
    assert main(["export", "colmap", str(bad), "--out", str(out), "--capture", str(cap)]) == 2
    err = capsys.readouterr().err
    assert "points.ply: no such file" in err and "Traceback" not in err
    shutil.copy(rec / "points.ply", bad / "points.ply")
    (bad / "mvs" / "normal" / "05.npy").unlink()
    assert main(["export", "colmap", str(bad), "--out", str(out), "--capture", str(cap)]) == 2
    assert "normal/05.npy: no such file" in capsys.readouterr().err
    shutil.copy(rec / "mvs" / "normal" / "05.npy", bad / "mvs" / "normal" / "05.npy")
    (bad / "reconstruct.json").write_text(json.dumps({**json.loads((rec / "reconstruct.json").read_text()),
                                                      "capture": "moved-away"}))
    assert main(["export", "colmap", str(bad), "--out", str(out)]) == 2
    assert "reconstruct.json: field 'capture'" in capsys.readouterr().err and not out.exists()
    out.mkdir()
    assert main(["export", "colmap", str(bad), "--out", str(out), "--capture", str(cap)]) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err
    assert main(["export", "colmap", str(bad), "--out", str(out), "--capture", str(cap), "--overwrite"]) == 0
    assert (out / "fused.ply").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec", "ws"]  # no temporary folders left
