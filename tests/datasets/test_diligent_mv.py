"""DiLiGenT-MV reader and the virtual DiLiGenT-MV writer: round trip, light frame, corrupt inputs."""

from __future__ import annotations

import shutil
import warnings

import numpy as np
import pytest
import scipy.io

from lumimvs.capture.scenes import load_scene
from lumimvs.datasets import diligent_synth as synth
from lumimvs.datasets.diligent_mv import (
    RotationWarning,
    open_object,
    photo_name,
    ps_to_opencv,
    turntable_angles,
)
from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.files import OutputExistsError
from lumimvs.io.images import read_png, write_png

W, H, VIEWS = 64, 54, 3


@pytest.fixture(scope="module")
def blob_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("dmv")
    cfg = synth.SynthConfig(width=W, height=H, views=VIEWS, seed=3)
    synth.write_object(root, "blob", cfg, progress=False)
    return root, cfg


def _copy(blob_root, tmp_path):
    root, _ = blob_root
    shutil.copytree(root, tmp_path / "r")
    return tmp_path / "r", tmp_path / "r" / "mvpmsData" / "blobPNG"


# ------------------------------------------------------------------ round trip
def test_reader_reads_writer_folder_exactly(blob_root):
    root, cfg = blob_root
    obj = open_object(root, "blob")
    assert (obj.width, obj.height, obj.num_views) == (W, H, VIEWS)

    # cameras: what the writer rendered with, to 1e-9
    scene = load_scene(cfg.scene)
    K, angles, poses = synth.camera_setup(scene, cfg)
    np.testing.assert_allclose(obj.K, K, atol=1e-9, rtol=0)
    for v, T in enumerate(poses):
        np.testing.assert_allclose(obj.views[v].cam_from_object, T, atol=1e-9, rtol=0)
    theta, axis = obj.view_angles()
    np.testing.assert_allclose(theta, angles, atol=1e-9)
    np.testing.assert_allclose(axis, [0, 0, 1], atol=1e-9)

    # lights: OpenCV camera frame, to 1e-9; the board is in front of the object, i.e. towards the camera (-z)
    dirs_ps, inten = synth.light_setup(cfg.seed)
    for v in obj.views:
        np.testing.assert_allclose(v.light_dirs, dirs_ps * [1, -1, -1], atol=1e-9, rtol=0)
        np.testing.assert_allclose(v.light_intensities, inten, atol=1e-9, rtol=0)
        assert np.all(v.light_dirs[:, 2] < -0.7)          # within 45 degrees of the axis, towards the camera
    # light 1 is the board's top-left corner: left (x < 0) and, in OpenCV, up means y < 0
    assert obj.views[0].light_dirs[0, 0] < 0 and obj.views[0].light_dirs[0, 1] < 0

    # photos: bit-exact as uint16 (re-rendered here with the writer's own steps and seeds)
    dirs_cv = ps_to_opencv(dirs_ps)
    peak = 0.0
    for v in sorted({0, VIEWS // 2}):
        hits, _, _ = synth._render_view(scene, K, poses[v], W, H, dirs_cv, stride=2)
        peak = max(peak, float((hits.radiance * inten[None]).max()))
    gain = 1.0 / (peak * cfg.headroom)
    for v in range(VIEWS):
        hits, _, _ = synth._render_view(scene, K, poses[v], W, H, dirs_cv)
        rng = np.random.default_rng([cfg.seed, v])
        want = np.zeros((96, H * W, 3), np.uint16)
        for k in range(96):
            img = np.zeros((H * W, 3))
            img[hits.pixel] = hits.radiance[:, k, :] * inten[k] * gain
            want[k] = synth._expose(img, cfg, rng)
        raw = obj.raw_photos(v)
        assert raw.dtype == np.uint16
        np.testing.assert_array_equal(raw, want.reshape(96, H, W, 3))
        mask = obj.mask(v)
        np.testing.assert_array_equal(mask.ravel(), np.isin(np.arange(H * W), hits.pixel))
    # the division by the light intensities, per channel
    some = obj.photos(1, [0, 40, 95])
    raw = obj.raw_photos(1, [0, 40, 95]).astype(np.float32) / 65535
    np.testing.assert_allclose(some, raw / inten[[0, 40, 95]][:, None, None, :].astype(np.float32), rtol=1e-6)

    # the mesh is the scene's, and the cameras project it onto the masks
    mesh = obj.mesh()
    np.testing.assert_allclose(mesh.vertices, scene.mesh.vertices, atol=1e-4)
    for v in range(VIEWS):
        uv, z = obj.camera(v).project(mesh.vertices)
        ys, xs = np.nonzero(obj.mask(v))
        assert np.all(z > 0)
        assert abs(uv[:, 0].min() - xs.min()) < 1.5 and abs(uv[:, 0].max() - xs.max()) < 1.5
        assert abs(uv[:, 1].min() - ys.min()) < 1.5 and abs(uv[:, 1].max() - ys.max()) < 1.5


def test_writer_refuses_existing_object(blob_root):
    root, cfg = blob_root
    with pytest.raises(OutputExistsError, match="blobPNG.*--overwrite"):
        synth.write_object(root, "blob", cfg, progress=False)


# ------------------------------------------------------------------ light frame: a known answer
def test_lambertian_sphere_photometric_stereo_normals(tmp_path):
    """Least-squares photometric stereo on the reader's output gives the sphere's true normals in
    the OpenCV camera frame (a flipped y or z in the light conversion breaks this badly)."""
    rho = np.array([0.6, 0.4, 0.2])
    scene = {"name": "lambert-sphere", "shape": {"type": "sphere", "radius": 50, "subdivisions": 5},
             "size": 100, "center": [0, 0, 50],
             "material": {"type": "uniform", "rho_d": rho.tolist(), "rho_s": 0.0, "alpha_x": 0.1, "alpha_y": 0.1}}
    cfg = synth.SynthConfig(scene=scene, width=W, height=H, views=2, noise=False)
    synth.write_object(tmp_path, "sphere", cfg, progress=False)
    obj = open_object(tmp_path, "sphere")
    v = 1
    view = obj.views[v]
    I = obj.photos(v)                                      # (96, H, W, 3), divided by the intensities
    mask = obj.mask(v)
    cam = obj.camera(v)
    # true normals: ray / analytic sphere intersection, object frame -> camera frame
    ys, xs = np.nonzero(mask)
    _, d = cam.pixel_rays(np.stack([xs, ys], 1).astype(float))
    o, c, r = cam.center, np.array([0.0, 0.0, 50.0]), 50.0
    b = d @ (o - c)
    disc = b ** 2 - (np.sum((o - c) ** 2) - r ** 2)
    keep = disc > 0
    s = -b[keep] - np.sqrt(disc[keep])
    n_true = ((o + s[:, None] * d[keep]) - c) / r @ view.R.T
    ys, xs = ys[keep], xs[keep]
    L = view.light_dirs
    # the file's numbers, converted by hand: (x right, y up, z towards the camera) -> OpenCV
    np.testing.assert_allclose(L, np.loadtxt(view.directory / "light_directions.txt") * [1, -1, -1], atol=1e-12)
    errs, albedo = [], []
    for y, x, nt in zip(ys, xs, n_true):
        lit = L @ nt > 0.05                               # attached shadows give 0: leave those lights out
        if lit.sum() < 20 or nt[2] > -0.3:
            continue
        g, *_ = np.linalg.lstsq(L[lit], I[lit, y, x, :], rcond=None)   # (3, 3): per channel
        n = g.sum(1) / np.linalg.norm(g.sum(1))
        errs.append(np.degrees(np.arccos(np.clip(n @ nt, -1, 1))))
        albedo.append(np.linalg.norm(g, axis=0))
    errs = np.array(errs)
    assert len(errs) > 300
    assert np.median(errs) < 0.6 and np.percentile(errs, 95) < 1.5, (np.median(errs), errs.max())
    albedo = np.array(albedo)
    np.testing.assert_allclose(albedo.mean(0) / albedo.mean(0)[0], rho / rho[0], rtol=0.01)
    assert np.all(albedo.std(0) / albedo.mean(0) < 0.02)   # one albedo: the intensities are divided out


# ------------------------------------------------------------------ corrupt inputs
def test_missing_view_folder(blob_root, tmp_path):
    root, obj_dir = _copy(blob_root, tmp_path)
    shutil.rmtree(obj_dir / "view_02")
    with pytest.raises(FormatError, match=r"view_02: no such folder"):
        open_object(root, "blob")


def test_last_view_missing_against_calibration(blob_root, tmp_path):
    root, obj_dir = _copy(blob_root, tmp_path)
    shutil.rmtree(obj_dir / "view_03")
    with pytest.raises(FormatError, match=r"view_03: no such folder: the calibration has 3 views"):
        open_object(root, "blob")


def test_95_line_light_file(blob_root, tmp_path):
    root, obj_dir = _copy(blob_root, tmp_path)
    p = obj_dir / "view_02" / "light_directions.txt"
    p.write_text("".join(p.read_text().splitlines(keepends=True)[:95]))
    with pytest.raises(FormatError, match=r"view_02/light_directions.txt: expected 96 lines of 3 numbers .*got 95 lines"):
        open_object(root, "blob")


def test_bad_intensity_file(blob_root, tmp_path):
    root, obj_dir = _copy(blob_root, tmp_path)
    p = obj_dir / "view_01" / "light_intensities.txt"
    lines = p.read_text().splitlines(keepends=True)
    lines[7] = "1.0 abc 1.0\n"
    p.write_text("".join(lines))
    with pytest.raises(FormatError, match=r"view_01/light_intensities.txt: not a table of numbers"):
        open_object(root, "blob")


def test_8bit_photo(blob_root, tmp_path):
    root, obj_dir = _copy(blob_root, tmp_path)
    p = obj_dir / "view_01" / photo_name(4)
    write_png(p, (read_png(p) >> 8).astype(np.uint8))
    with pytest.raises(FormatError, match=r"view_01/005.png: 8-bit PNG"):
        open_object(root, "blob")
    # and when reading the pixels without the up-front check
    obj = open_object(root, "blob", check_photos=False)
    with pytest.raises(FormatError, match=r"view_01/005.png: 8-bit photo"):
        obj.raw_photos(0)


def test_mat_without_KK(blob_root, tmp_path):
    root, obj_dir = _copy(blob_root, tmp_path)
    p = obj_dir / "Calib_Results.mat"
    mat = {k: v for k, v in scipy.io.loadmat(str(p)).items() if not k.startswith("__") and k != "KK"}
    scipy.io.savemat(str(p), mat)
    with pytest.raises(FormatError, match=r"Calib_Results.mat: field 'KK': missing"):
        open_object(root, "blob")


def test_not_a_mat_file_and_missing_files(blob_root, tmp_path):
    root, obj_dir = _copy(blob_root, tmp_path)
    (obj_dir / "view_02" / "mask.png").unlink()
    with pytest.raises(FormatError, match=r"view_02/mask.png: no such file"):
        open_object(root, "blob")
    (obj_dir / "mesh_Gt.ply").unlink()
    with pytest.raises(FormatError, match=r"mesh_Gt.ply: no such file"):
        open_object(root, "blob")
    (obj_dir / "Calib_Results.mat").write_text("hello")
    with pytest.raises(FormatError, match=r"Calib_Results.mat: not a readable MATLAB file"):
        open_object(root, "blob")
    with pytest.raises(LumimvsError, match=r"cowPNG: no such folder \(objects here: blob\)"):
        open_object(root, "cow")


def test_rotations_repaired_or_refused(blob_root, tmp_path):
    root, obj_dir = _copy(blob_root, tmp_path)
    p = obj_dir / "Calib_Results.mat"
    mat = {k: v for k, v in scipy.io.loadmat(str(p)).items() if not k.startswith("__")}
    R = mat["Rc_2"].copy()
    mat["Rc_2"] = R + 1e-5 * np.array([[0, 1, 0], [0, 0, 0], [0, 0, 1]])
    scipy.io.savemat(str(p), mat)
    with pytest.warns(RotationWarning, match="Rc_2 is not orthonormal"):
        obj = open_object(root, "blob")
    Rr = obj.views[1].R
    np.testing.assert_allclose(Rr @ Rr.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(Rr, R, atol=3e-5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the untouched views are kept as stored: no warning for them
        np.testing.assert_array_equal(obj.views[0].R, mat["Rc_1"])
    mat["Rc_2"] = R * 1.5
    scipy.io.savemat(str(p), mat)
    with pytest.raises(FormatError, match=r"field 'Rc_2': not a rotation"):
        open_object(root, "blob")
    mat["Rc_2"] = R @ np.diag([1, 1, -1])
    scipy.io.savemat(str(p), mat)
    with pytest.raises(FormatError, match=r"field 'Rc_2': not a rotation .*det = -1"):
        open_object(root, "blob")


def test_turntable_angles_known_answer():
    from scipy.spatial.transform import Rotation

    from lumimvs.rig.turntable import rotation_z

    tilt = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix()
    th = np.array([0.0, 0.4, 2.0, 3.5, 5.9])
    Rs = [tilt @ rotation_z(t) for t in th]
    got, axis = turntable_angles(Rs)
    np.testing.assert_allclose(got, th, atol=1e-9)
    np.testing.assert_allclose(axis, [0, 0, 1], atol=1e-9)
