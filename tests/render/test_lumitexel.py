import numpy as np
import pytest
from helpers import random_points

from lumimvs.render import SurfacePoints, render_lumitexels
from lumimvs.rig import AngularProfile, Camera, LedArray, Rig, Turntable, get_preset, rotation_z


def fast_tolerance(points: SurfacePoints) -> np.ndarray:
    """Per-point tolerance of float32 against float64, relative to the lumitexel's maximum.

    The GGX lobe's sensitivity to the half vector grows as 1 / alpha, so float32 rounding of the
    directions (~6e-8) becomes ~1e-6 / alpha in the specular peak; 1e-5 wherever alpha >= 0.2.
    """
    return np.maximum(1e-5, 2e-6 / np.minimum(points.alpha_x, points.alpha_y))


def rel_error(a, b):
    """Per-point max |a - b| divided by the reference lumitexel's max (``(P, ..., L)`` arrays)."""
    axes = tuple(range(1, b.ndim))
    scale = np.abs(b).max(axis=axes)
    return np.abs(a - b).max(axis=axes) / np.where(scale > 0, scale, 1.0)


@pytest.mark.parametrize("preset", ["lightstage-paper", "lightstage-lite"])
@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_fast_matches_reference(preset, backend, rng):
    rig = get_preset(preset)
    pts = random_points(rng, 48)
    theta = rng.uniform(0, 2 * np.pi, 48)
    ref = render_lumitexels(pts, rig, theta, backend="reference")
    fast = render_lumitexels(pts, rig, theta, backend=backend)
    assert fast.dtype == np.float32 and fast.shape == (48, rig.n_leds)
    assert (ref.max(axis=1) > 0).sum() > 10  # enough points face the camera to test anything
    err = rel_error(fast, ref)
    assert np.all(err <= fast_tolerance(pts)), (err.max(), fast_tolerance(pts)[np.argmax(err)])


def test_fast_matches_reference_rough_materials_1e5(rng):
    rig = get_preset("lightstage-paper")
    pts = random_points(rng, 48, alpha=(0.2, 0.5))
    theta = rng.uniform(0, 2 * np.pi, 48)
    err = rel_error(render_lumitexels(pts, rig, theta), render_lumitexels(pts, rig, theta, backend="reference"))
    assert err.max() <= 1e-5


def test_rgb_channels(rng):
    rig = get_preset("lightstage-lite")
    pts = random_points(rng, 16, channels=3)
    theta = rng.uniform(0, 2 * np.pi, 16)
    fast = render_lumitexels(pts, rig, theta)
    ref = render_lumitexels(pts, rig, theta, backend="reference")
    assert fast.shape == (16, 3, rig.n_leds)
    assert np.all(rel_error(fast, ref) <= fast_tolerance(pts))
    # each channel equals a grey render with that channel's albedo
    grey = SurfacePoints(pts.position, pts.normal, pts.tangent, pts.rho_d[:, 1], pts.rho_s, pts.alpha_x, pts.alpha_y)
    np.testing.assert_allclose(fast[:, 1], render_lumitexels(grey, rig, theta), rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("profile", [AngularProfile("cosine_power", exponent=3.0),
                                     AngularProfile("table", angles_deg=(0, 30, 60, 80), values=(1.0, 0.9, 0.4, 0.05))])
def test_profiles(profile, rng):
    base = get_preset("lightstage-lite")
    leds = LedArray(base.leds.positions, base.leds.normals, base.leds.intensities, profile, base.leds.layout)
    rig = Rig(leds, base.camera, base.turntable)
    pts = random_points(rng, 16, alpha=(0.1, 0.5))
    theta = rng.uniform(0, 2 * np.pi, 16)
    ref = render_lumitexels(pts, rig, theta, backend="reference")
    # the table is resampled on a 4097-entry cos grid in the kernel: 1e-3 of the peak
    tol = 1e-5 if profile.kind == "cosine_power" else 2e-3
    for backend in ("numba", "torch"):
        assert rel_error(render_lumitexels(pts, rig, theta, backend=backend), ref).max() <= tol


def one_led_rig(led_pos, led_normal, intensity=2.0, eye=(0.0, -300.0, 300.0)):
    leds = LedArray(np.array([led_pos], float), np.array([led_normal], float), np.array([intensity]))
    K = np.array([[500.0, 0, 255.5], [0, 500, 191.5], [0, 0, 1]])
    cam = Camera(512, 384, K, Camera.look_at(eye, (0, 0, 0)))
    return Rig(leds, cam, Turntable.uniform(4))


def test_lambertian_closed_form():
    # point at the origin, normal +z; LED at (120, 0, 160): r = 200, cos_i = 0.8
    n_l = -np.array([120.0, 0, 160]) / 200.0  # LED faces the point: emission angle 0
    tilt = np.array([0.6, 0.0, -0.8])          # a second LED normal, emission cos = -(w_i . n_l)
    pts = SurfacePoints(np.zeros((1, 3)), np.array([[0.0, 0, 1]]), np.array([[1.0, 0, 0]]),
                        np.array([0.6]), np.array([0.0]), np.array([0.2]), np.array([0.2]))
    for normal in (n_l, tilt / np.linalg.norm(tilt)):
        rig = one_led_rig((120.0, 0, 160), normal)
        cos_emit = max(0.0, -np.dot(np.array([120.0, 0, 160]) / 200, normal))
        expected = 0.6 / np.pi * 2.0 * cos_emit * 0.8 / 200.0**2
        for backend in ("reference", "numba", "torch"):
            got = render_lumitexels(pts, rig, 0.0, backend=backend)[0, 0]
            assert got == pytest.approx(expected, rel=1e-6), backend


def test_zero_below_surface():
    pts = SurfacePoints(np.zeros((1, 3)), np.array([[0.0, 0, 1]]), np.array([[1.0, 0, 0]]),
                        np.array([0.5]), np.array([3.0]), np.array([0.1]), np.array([0.1]))
    below_led = one_led_rig((100.0, 0, -50), (-1.0, 0, 0))
    below_cam = one_led_rig((0.0, 0, 200), (0, 0, -1.0), eye=(0, -300, -100))
    for rig in (below_led, below_cam):
        for backend in ("reference", "numba", "torch"):
            assert render_lumitexels(pts, rig, 0.0, backend=backend)[0, 0] == 0.0


def test_led_behind_its_emission_plane_is_dark():
    pts = SurfacePoints(np.zeros((1, 3)), np.array([[0.0, 0, 1]]), np.array([[1.0, 0, 0]]),
                        np.array([0.5]), np.array([0.0]), np.array([0.1]), np.array([0.1]))
    rig = one_led_rig((0.0, 0, 200), (0, 0, 1.0))  # faces away from the point
    assert render_lumitexels(pts, rig, 0.0)[0, 0] == 0.0


def test_turntable_equals_moving_camera_and_leds(rng):
    rig = get_preset("lightstage-lite")
    pts = random_points(rng, 24)
    theta = 0.7
    turned = render_lumitexels(pts, rig, theta, backend="reference")
    # the same picture: object fixed, camera and LEDs rotated by -theta
    R = rotation_z(-theta)
    leds = LedArray(rig.leds.positions @ R.T, rig.leds.normals @ R.T, rig.leds.intensities)
    moved_cam = rig.camera.cam_from_world.copy()
    W = np.eye(4)
    W[:3, :3] = R
    cam = Camera(rig.camera.width, rig.camera.height, rig.camera.K, moved_cam @ np.linalg.inv(W))
    moved = Rig(leds, cam, rig.turntable)
    np.testing.assert_allclose(render_lumitexels(pts, moved, 0.0, backend="reference"), turned, rtol=1e-9, atol=1e-15)
    assert np.abs(turned).max() > 0


def test_visibility_and_out_buffer(rng):
    rig = get_preset("lightstage-lite")
    pts = random_points(rng, 8)
    vis = (rng.uniform(size=(8, rig.n_leds)) > 0.5).astype(np.float32)
    out = np.empty((8, 1, rig.n_leds), np.float32)
    a = render_lumitexels(pts, rig, 0.3, visibility=vis, out=out)
    b = render_lumitexels(pts, rig, 0.3, backend="reference", visibility=vis)
    assert np.shares_memory(a, out)
    assert np.all(a[vis == 0] == 0)
    assert np.all(rel_error(a, b) <= fast_tolerance(pts))
    with pytest.raises(ValueError, match="out must be"):
        render_lumitexels(pts, rig, 0.3, out=np.empty((8, rig.n_leds), np.float32))


def test_diffuse_specular_split(rng):
    from lumimvs.render.lumitexel import render_diffuse_specular

    rig = get_preset("lightstage-lite")
    pts = random_points(rng, 12, channels=3)
    vis = (rng.uniform(size=(12, rig.n_leds)) > 0.3).astype(np.float32)
    ds = render_diffuse_specular(pts, rig, 0.9, visibility=vis)
    rgb = render_lumitexels(pts, rig, 0.9, visibility=vis)
    rebuilt = pts.rho_d[:, :, None] / np.pi * ds[:, None, 0] + ds[:, None, 1]
    np.testing.assert_allclose(rebuilt, rgb, rtol=1e-5, atol=1e-7 * np.abs(rgb).max())


def test_per_cell_visibility_equals_per_led(rng):
    """A ``(P, n_cells)`` visibility read through each LED's cell index = the expanded ``(P, L)`` one."""
    from lumimvs.render.lumitexel import render_diffuse_specular

    rig = get_preset("lightstage-lite")
    pts = random_points(rng, 10, channels=3)
    cells = rng.integers(0, 7, rig.n_leds)
    vis = (rng.uniform(size=(10, 7)) > 0.4).astype(np.float32)
    per_cell = render_diffuse_specular(pts, rig, 0.4, visibility=vis, visibility_cells=cells)
    per_led = render_diffuse_specular(pts, rig, 0.4, visibility=np.take(vis, cells, axis=1))
    np.testing.assert_array_equal(per_cell, per_led)
    shadowed = np.take(vis, cells, axis=1) == 0  # (P, L)
    assert shadowed.any() and np.all(per_cell.transpose(1, 0, 2)[:, shadowed] == 0)
    assert np.abs(per_cell).max() > 0
    with pytest.raises(ValueError, match="visibility_cells"):
        render_diffuse_specular(pts, rig, 0.4, visibility_cells=cells)
