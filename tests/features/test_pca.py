import numpy as np
import pytest

from lumimvs.features.pca import fit_pca


def test_pca_recovers_known_axes(rng):
    # anisotropic Gaussian with known principal axes and variances
    Q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    sd = np.array([5.0, 3.0, 2.0, 1.0, 0.5, 0.1])
    x = (rng.normal(size=(200_000, 6)) * sd) @ Q.T + 7.0
    p = fit_pca(x, 3)
    np.testing.assert_allclose(p.explained_variance, sd[:3] ** 2, rtol=0.02)
    np.testing.assert_allclose(np.abs(p.components @ Q[:, :3]), np.eye(3), atol=0.01)
    np.testing.assert_allclose(p.mean, 7.0, atol=0.05)
    y = p.transform(x)
    np.testing.assert_allclose(y.var(axis=0), sd[:3] ** 2, rtol=0.02)
    assert p.to_dict()["explained_fraction"] == pytest.approx(np.sum(sd[:3] ** 2) / np.sum(sd**2), rel=0.02)


def test_full_pca_is_a_rotation(rng):
    x = rng.normal(size=(500, 4))
    p = fit_pca(x, 4)
    np.testing.assert_allclose(p.components @ p.components.T, np.eye(4), atol=1e-10)
    np.testing.assert_allclose(p.transform(x) @ p.components + p.mean, x, atol=1e-5)


def test_bad_input():
    with pytest.raises(ValueError):
        fit_pca(np.zeros((1, 3)), 2)
    with pytest.raises(ValueError):
        fit_pca(np.zeros((10, 3)), 4)
