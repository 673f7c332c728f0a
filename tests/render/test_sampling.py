import numpy as np

from lumimvs.render import render_lumitexels
from lumimvs.render.sampling import SamplingConfig, facing_camera, sample_points, sample_training_batch
from lumimvs.rig import get_preset, rotation_z

RIG = get_preset("lightstage-lite")


def test_batch_is_reproducible_and_shaped():
    a = sample_training_batch(RIG, 25, np.random.default_rng(7))
    b = sample_training_batch(RIG, 25, np.random.default_rng(7))
    c = sample_training_batch(RIG, 25, np.random.default_rng(8))
    assert a.lumitexels.shape == (25, 2, RIG.n_leds) and a.lumitexels.dtype == np.float32
    assert a.view_spec.shape == (25, 2, 2)
    np.testing.assert_array_equal(a.lumitexels, b.lumitexels)
    np.testing.assert_array_equal(a.theta, b.theta)
    assert not np.array_equal(a.lumitexels, c.lumitexels)


def test_both_views_face_the_camera_and_render_matches():
    batch = sample_training_batch(RIG, 200, np.random.default_rng(0))
    assert facing_camera(batch.points, batch.theta, RIG.camera.center).all()
    # independent check of visibility: n . w_o in the world frame at each angle
    for j in range(2):
        R = rotation_z(batch.theta[:, j])
        n = np.einsum("kij,kj->ki", R, batch.points.normal)
        x = np.einsum("kij,kj->ki", R, batch.points.position)
        assert np.all(np.sum(n * (RIG.camera.center - x), axis=1) > 0)
        np.testing.assert_array_equal(batch.lumitexels[:, j], render_lumitexels(batch.points, RIG, batch.theta[:, j]))
    assert np.all(batch.lumitexels.max(axis=2) > 0)
    np.testing.assert_allclose(batch.view_spec[..., 0], np.cos(batch.theta), atol=1e-7)


def test_parameter_distribution():
    pts = sample_points(np.random.default_rng(3), 20000, RIG)
    lo, hi = RIG.working_volume
    assert np.all(pts.position >= lo) and np.all(pts.position <= hi)
    np.testing.assert_allclose(np.linalg.norm(pts.normal, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(np.sum(pts.normal * pts.tangent, axis=1), 0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pts.tangent, axis=1), 1, atol=1e-12)
    assert abs(pts.normal.mean(axis=0)).max() < 0.03  # uniform on the sphere
    a = np.stack([pts.alpha_x, pts.alpha_y], 1)
    assert a.min() >= 0.006 and a.max() <= 0.5
    assert not np.any(np.all(a > 0.35, axis=1))
    # log-uniform: the median of log alpha is near the middle of the (truncated) range
    assert abs(np.median(np.log(pts.alpha_x)) - np.log(np.sqrt(0.006 * 0.5))) < 0.15
    assert 0 <= pts.rho_d.min() and pts.rho_d.max() <= 1 and pts.rho_s.max() <= 10
    assert abs(pts.rho_s.mean() - 5) < 0.15


def test_noise_option():
    clean = sample_training_batch(RIG, 50, np.random.default_rng(1))
    noisy = sample_training_batch(RIG, 50, np.random.default_rng(1), SamplingConfig(noise_sigma=0.05))
    # same points, same views (the noise is drawn after everything else)
    np.testing.assert_array_equal(clean.theta, noisy.theta)
    ratio = noisy.lumitexels[clean.lumitexels > 1e-6] / clean.lumitexels[clean.lumitexels > 1e-6]
    assert abs(ratio.mean() - 1) < 0.005 and abs(ratio.std() - 0.05) < 0.005
