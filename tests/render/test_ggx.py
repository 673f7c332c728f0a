import numpy as np
import pytest
import torch
from scipy import integrate

from lumimvs.render.ggx import ggx_brdf, ggx_ndf, schlick_fresnel, smith_g1


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("ax,ay", [(0.3, 0.3), (0.08, 0.08), (0.05, 0.4), (0.5, 0.12)])
def test_ndf_projected_area_integrates_to_one(ax, ay):
    def integrand(theta, phi):
        h = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
        return ggx_ndf(h, ax, ay) * np.cos(theta) * np.sin(theta)

    # the lobe is narrow for small alpha: split theta where most of the mass lies
    edge = min(np.pi / 2, 8 * max(ax, ay))
    total = sum(integrate.dblquad(integrand, 0, 2 * np.pi, a, b, epsabs=1e-10, epsrel=1e-8)[0]
                for a, b in ((0, edge), (edge, np.pi / 2)) if b > a)
    assert total == pytest.approx(1.0, abs=2e-6)


def test_ndf_peak_value():
    # D(n) = 1 / (pi ax ay): the closed form at the normal
    assert ggx_ndf(np.array([0.0, 0, 1]), 0.1, 0.3) == pytest.approx(1 / (np.pi * 0.03))
    assert ggx_ndf(np.array([0.0, 0.6, -0.8]), 0.1, 0.3) == 0.0


def test_brdf_reciprocity(rng):
    wi = _unit(rng.normal(size=(1000, 3)))
    wo = _unit(rng.normal(size=(1000, 3)))
    wi[:, 2], wo[:, 2] = np.abs(wi[:, 2]), np.abs(wo[:, 2])
    ax, ay = np.exp(rng.uniform(np.log(0.006), np.log(0.5), (2, 1000)))
    rd, rs = rng.uniform(0, 1, 1000), rng.uniform(0, 10, 1000)
    f1 = ggx_brdf(wi, wo, rd, rs, ax, ay)
    f2 = ggx_brdf(wo, wi, rd, rs, ax, ay)
    np.testing.assert_allclose(f1, f2, rtol=1e-12)
    assert np.all(f1 > 0)


def test_brdf_zero_below_surface():
    up, down = np.array([0.0, 0.6, 0.8]), np.array([0.0, 0.6, -0.8])
    assert ggx_brdf(down, up, 0.5, 1.0, 0.1, 0.1) == 0
    assert ggx_brdf(up, down, 0.5, 1.0, 0.1, 0.1) == 0


def test_brdf_lambert_and_mirror_closed_forms():
    w = _unit(np.array([0.3, -0.2, 0.9]))
    assert ggx_brdf(w, np.array([0.0, 0, 1]), 0.7, 0.0, 0.1, 0.1) == pytest.approx(0.7 / np.pi)
    # specular at the mirror configuration, normal incidence: D(n) F0 G1^2 / 4
    n = np.array([0.0, 0, 1])
    expect = 1 / (np.pi * 0.01) * 0.04 * 1.0 / 4
    assert ggx_brdf(n, n, 0.0, 1.0, 0.1, 0.1) == pytest.approx(expect)
    assert smith_g1(n, 0.3, 0.3) == pytest.approx(1.0)
    assert schlick_fresnel(0.0) == pytest.approx(1.0)


def test_numpy_and_torch_agree(rng):
    wi = _unit(rng.normal(size=(200, 3)))
    wo = _unit(rng.normal(size=(200, 3)))
    args = (0.4, 3.0, 0.05, 0.2)
    f_np = ggx_brdf(wi, wo, *args)
    f_t = ggx_brdf(torch.tensor(wi), torch.tensor(wo), *args).numpy()
    np.testing.assert_allclose(f_np, f_t, rtol=1e-12)
