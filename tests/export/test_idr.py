"""``lumimvs export idr``: cameras, masks and normals as IDR / NeuS / SuperNormal / RNb-NeuS read them."""

import json
import shutil

import numpy as np
import pytest
import trimesh
from scipy.linalg import rq
from scipy.ndimage import binary_dilation
from scipy.spatial import cKDTree

from lumimvs.capture.format import load_capture
from lumimvs.cli import main
from lumimvs.export.idr import decode_normals_rnb, write_exr
from lumimvs.export.source import cams_from_object
from lumimvs.io.images import read_image

pytestmark = pytest.mark.slow  # on the shared small reconstruction (small_rec)


def _read_exr(path):
    OpenEXR = pytest.importorskip("OpenEXR")
    return OpenEXR.File(str(path)).channels()["RGB"].pixels


def _angle_deg(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1, 1)))


@pytest.fixture(scope="module")
def idr_capture(small_rec, tmp_path_factory):
    out = tmp_path_factory.mktemp("idr") / "IDR"
    assert main(["export", "idr", str(small_rec[0]), "--out", str(out)]) == 0
    return out


def test_world_mats_project_the_mesh_onto_the_masks(small_rec, idr_capture):
    cap_dir, _ = small_rec
    cam = np.load(idr_capture / "cameras.npz")
    assert (idr_capture / "cameras_sphere.npz").read_bytes() == (idr_capture / "cameras.npz").read_bytes()
    V = trimesh.load(cap_dir / "gt" / "mesh.ply", force="mesh").vertices
    Xh = np.concatenate([V, np.ones((len(V), 1))], 1)
    cap = load_capture(cap_dir)
    mesh = trimesh.load(cap_dir / "gt" / "mesh.ply", force="mesh")
    vtree = cKDTree(mesh.vertices)
    for i in range(12):
        mask = read_image(idr_capture / "mask" / f"{i:03d}.png") > 127
        assert mask.shape == (90, 123) and read_image(idr_capture / "image" / f"{i:03d}.png").shape == (90, 123, 3)
        y = Xh @ cam[f"world_mat_{i}"].T
        u, v = np.round(y[:, 0] / y[:, 2]).astype(int), np.round(y[:, 1] / y[:, 2]).astype(int)
        assert np.all((u >= 0) & (u < 123) & (v >= 0) & (v < 90))
        # every vertex projects onto the mask or next to it (a vertex on the silhouette may fall in a
        # pixel whose centre ray misses: at 123 x 90 the egg is ~35 pixels tall)
        assert np.all(binary_dilation(mask)[v, u]) and np.mean(mask[v, u]) > 0.85, (i, np.mean(mask[v, u]))
        # sharper: the ground-truth depth of each pixel, taken back through world_mat_i, lands on the mesh
        gt_depth = np.load(cap_dir / "gt" / "views" / f"{i:02d}" / "depth.npy").astype(np.float64)
        rr, cc = np.nonzero(gt_depth > 0)
        dd = gt_depth[rr, cc]
        X = np.stack([cc * dd, rr * dd, dd, np.ones_like(dd)], 1) @ np.linalg.inv(cam[f"world_mat_{i}"]).T
        _, k = vtree.query(X[:, :3])                             # distance to the tangent plane at the nearest vertex
        off = np.abs(np.sum((X[:, :3] - mesh.vertices[k]) * mesh.vertex_normals[k], 1))
        assert np.median(off) < 0.05 and np.percentile(off, 95) < 0.2, (np.median(off), np.percentile(off, 95))
        # the loaders' decomposition (IDR's load_K_Rt_from_P) of world_mat @ scale_mat gives K unchanged
        P = (cam[f"world_mat_{i}"] @ cam[f"scale_mat_{i}"])[:3]
        Kd, Rd = rq(P[:, :3])
        Kd = Kd @ np.diag(np.sign(np.diag(Kd)))
        assert np.allclose(Kd / Kd[2, 2], cap.rig.camera.K, atol=1e-9)
        centre = -np.linalg.solve(P[:, :3], P[:, 3])              # camera centre in unit-sphere coordinates
        assert np.linalg.norm(centre) > 1.5
    S = cam["scale_mat_0"]
    unit = (Xh @ np.linalg.inv(S).T)[:, :3]
    r = np.linalg.norm(unit, axis=1)
    assert r.max() < 1 and r.max() > 0.5, r.max()                 # inside the unit sphere, and not lost in it
    assert np.allclose(S[:3, :3], S[0, 0] * np.eye(3))


def test_normals_as_rnb_neus_and_supernormal_read_them(small_rec, idr_capture):
    cap_dir, _ = small_rec
    cams = cams_from_object(load_capture(cap_dir))
    errs = []
    for i in (0, 5):
        png = read_image(idr_capture / "normal" / f"{i:03d}.png")
        assert png.dtype == np.uint16 and png.shape == (90, 123, 3)
        n_cam = decode_normals_rnb(png)
        mask = read_image(idr_capture / "mask" / f"{i:03d}.png") > 127
        gt = np.load(cap_dir / "gt" / "views" / f"{i:02d}" / "normal.npy") @ cams[i][:3, :3].T   # object -> camera
        gmask = np.load(cap_dir / "gt" / "views" / f"{i:02d}" / "mask.npy") & mask
        errs.append(np.median(_angle_deg(n_cam[gmask], gt[gmask])))
        assert np.percentile(n_cam[mask][:, 2], 80) < 0               # camera frame: mostly facing the camera (-z)
        assert np.all(n_cam[~mask] == decode_normals_rnb(np.full(3, 32768)).reshape(1, 3))
        world = _read_exr(idr_capture / "normal_world" / f"{i:03d}.exr")
        assert np.all(world[~mask] == 0)
        assert np.allclose(world[mask], n_cam[mask] @ cams[i][:3, :3], atol=1e-4)
    assert max(errs) < 12, errs  # median; photometric stereo of a glossy egg (measured 7.7 and 8.0 deg)
    meta = json.loads((idr_capture / "lumimvs-export.json").read_text())
    assert meta["normals"] == "photometric-stereo"


def test_reconstruction_source_uses_its_maps(small_rec, tmp_path):
    cap_dir, rec = small_rec
    out = tmp_path / "idr"
    assert main(["export", "idr", str(rec), "--out", str(out)]) == 0
    n = np.load(rec / "mvs" / "normal" / "03.npy")
    d = np.load(rec / "mvs" / "depth" / "03.npy")
    mask = read_image(rec / "masks" / "03.png") > 127
    valid = mask & (d > 0)
    R = cams_from_object(load_capture(cap_dir))[3][:3, :3]
    world = _read_exr(out / "normal_world" / "003.exr")
    assert np.allclose(world[valid], n[valid].astype(np.float64) @ R, atol=1e-6) and np.all(world[~valid] == 0)
    assert np.allclose(decode_normals_rnb(read_image(out / "normal" / "003.png"))[valid], n[valid], atol=1e-4)
    assert not (out / "albedo").exists()
    assert main(["export", "idr", str(rec), "--out", str(out)]) == 2   # exists


def test_exr_writer_against_openexr(tmp_path, rng):
    a = rng.normal(size=(7, 5, 3)).astype(np.float32)
    assert np.array_equal(_read_exr(write_exr(tmp_path / "a.exr", a)), a)


def test_errors(small_rec, tmp_path, capsys):
    cap_dir, rec = small_rec
    (tmp_path / "empty").mkdir()
    assert main(["export", "idr", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert "neither a capture" in capsys.readouterr().err
    assert main(["export", "idr", str(cap_dir), "--out", str(tmp_path / "o"), "--normals", "mvs"]) == 2
    assert "needs a reconstruction" in capsys.readouterr().err
    bad = tmp_path / "cap"
    shutil.copytree(cap_dir, bad, ignore=shutil.ignore_patterns("gt"))
    shutil.rmtree(bad / "views" / "04")
    assert main(["export", "idr", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "views/04" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap", "empty"]  # nothing half-written
