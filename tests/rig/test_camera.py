import numpy as np
import pytest

from lumimvs.rig import Camera, Turntable, rotation_z


def _camera(dist=(0.08, -0.03, 0.002, -0.001, 0.01)):
    K = np.array([[800.0, 0.0, 255.5], [0, 810, 187.0], [0, 0, 1]])
    return Camera(512, 375, K, Camera.look_at((-395, 14, 325), (0, 0, 45)), np.array(dist))


def test_look_at_is_opencv():
    cam = _camera(dist=(0, 0, 0, 0, 0))
    R = cam.cam_from_world[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    uv, z = cam.project(np.array([[0.0, 0, 45], [0, 0, 100]]))
    np.testing.assert_allclose(uv[0], [255.5, 187.0], atol=1e-9)
    assert uv[1, 1] < 187.0  # up in the world is up (smaller v) in the image
    assert np.all(z > 0)


def test_projection_matches_pycolmap():
    pycolmap = pytest.importorskip("pycolmap")
    cam = _camera()
    k1, k2, p1, p2, k3 = cam.dist
    K = cam.K
    ref = pycolmap.Camera(model="FULL_OPENCV", width=512, height=375,
                          params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2], k1, k2, p1, p2, k3, 0, 0, 0])
    rng = np.random.default_rng(0)
    x = rng.uniform([-60, -60, -20], [60, 60, 110], (200, 3))
    uv, _ = cam.project(x)
    pc = x @ cam.cam_from_world[:3, :3].T + cam.cam_from_world[:3, 3]
    np.testing.assert_allclose(uv, ref.img_from_cam(pc), atol=1e-8)
    # and the inverse: COLMAP's cam_from_img gives normalised coordinates of the ray
    _, d = cam.pixel_rays(uv)
    dc = d @ cam.cam_from_world[:3, :3].T
    np.testing.assert_allclose(dc[:, :2] / dc[:, 2:], ref.cam_from_img(uv), atol=1e-9)


def test_pixel_rays_round_trip():
    cam = _camera()
    rng = np.random.default_rng(1)
    uv = rng.uniform([0, 0], [511, 374], (500, 2))
    origin, d = cam.pixel_rays(uv)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-12)
    back, z = cam.project(origin + 300 * d)
    np.testing.assert_allclose(back, uv, atol=1e-7)


def test_turntable():
    tt = Turntable.uniform(24)
    np.testing.assert_allclose(tt.angles[1], 2 * np.pi / 24)
    np.testing.assert_allclose(tt.world_from_object(6)[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)  # +90 deg
    np.testing.assert_allclose(tt.view_spec(3), [np.cos(np.pi / 4), np.sin(np.pi / 4)])
    R = rotation_z(np.array([0.1, 0.2]))
    assert R.shape == (2, 3, 3)
    np.testing.assert_allclose(R[0] @ R[1], rotation_z(0.3), atol=1e-12)
