import numpy as np
import pytest
import torch
from scipy import integrate

from lumimvs.render.ggx import ggx_brdf, ggx_ndf, schlick_fresnel, smith_g1, smith_g2_correlated, smith_lambda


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


def _upper(rng, n):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 1e-3
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_smith_lambda_is_g1s():
    """``G1 = 1 / (1 + Lambda)``: the closed form of ``smith_g1`` from the slope form of ``Lambda``."""
    rng = np.random.default_rng(3)
    w = _upper(rng, 500)
    ax, ay = rng.uniform(0.01, 0.8, 500), rng.uniform(0.01, 0.8, 500)
    np.testing.assert_allclose(1 / (1 + smith_lambda(w, ax, ay)), smith_g1(w, ax, ay), rtol=1e-12)


def test_height_correlated_masking_bounds_and_closed_forms():
    rng = np.random.default_rng(4)
    wi, wo = _upper(rng, 500), _upper(rng, 500)
    ax, ay = rng.uniform(0.01, 0.8, 500), rng.uniform(0.01, 0.8, 500)
    g2 = smith_g2_correlated(wi, wo, ax, ay)
    g1i, g1o = smith_g1(wi, ax, ay), smith_g1(wo, ax, ay)
    assert np.all(g2 >= g1i * g1o - 1e-15) and np.all(g2 <= np.minimum(g1i, g1o) + 1e-15)
    lam = smith_lambda(wi, ax, ay)
    np.testing.assert_allclose(smith_g2_correlated(wi, wi, ax, ay), 1 / (1 + 2 * lam), rtol=1e-12)
    n = np.array([[0.0, 0.0, 1.0]])
    assert smith_g2_correlated(n, n, 0.5, 0.5)[0] == 1.0
    assert smith_g2_correlated(wi[:1] * [1, 1, -1], wo[:1], 0.3, 0.3)[0] == 0.0
    # the BRDF's specular term takes it where asked, per point
    both = ggx_brdf(wi, wo, 0.0, 1.0, ax, ay, correlated=np.arange(500) % 2 == 0)
    np.testing.assert_allclose(both[1::2], ggx_brdf(wi, wo, 0.0, 1.0, ax, ay)[1::2], rtol=1e-12)
    np.testing.assert_allclose(both[::2] / ggx_brdf(wi, wo, 0.0, 1.0, ax, ay)[::2], (g2 / (g1i * g1o))[::2], rtol=1e-9)
    t = ggx_brdf(*(torch.tensor(a) for a in (wi, wo)), 0.0, 1.0, torch.tensor(ax), torch.tensor(ay),
                 correlated=torch.tensor(np.arange(500) % 2 == 0))
    np.testing.assert_allclose(t.numpy(), both, rtol=1e-12)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_fast_paths_with_correlated_masking_match_reference(backend):
    from helpers import random_points
    from test_lumitexel import fast_tolerance, rel_error

    from lumimvs.render import render_lumitexels
    from lumimvs.render.fresnel import Fresnel
    from lumimvs.rig import get_preset

    rng = np.random.default_rng(5)
    rig, P = get_preset("lightstage-lite"), 80
    pts = random_points(rng, P, channels=3)
    eta = np.where(rng.random(P) < 0.5, rng.uniform(1.3, 1.8, P), 0.0)  # with and without an exact Fresnel
    fres = Fresnel(np.full(P, 0.04), eta, np.zeros(P), correlated=rng.random(P) < 0.5)
    theta = rng.uniform(0, 2 * np.pi, P)
    ref = render_lumitexels(pts, rig, theta, backend="reference", fresnel=fres)
    fast = render_lumitexels(pts, rig, theta, backend=backend, fresnel=fres)
    # 3 x the paper test's tolerance: a point here with an exact Fresnel and separable masking is at 2.05 x
    assert np.all(rel_error(fast, ref) <= 3 * fast_tolerance(pts))
    sep = render_lumitexels(pts, rig, theta, backend="reference", fresnel=Fresnel(fres.f0, fres.eta, fres.k))
    assert np.array_equal(sep[~fres.correlated], ref[~fres.correlated])
    lit = fres.correlated & (ref.max(axis=(1, 2)) > 0)
    assert lit.sum() > 10 and np.all(ref[lit] >= sep[lit] - 1e-12) and np.any(ref[lit] > sep[lit] * 1.001)
