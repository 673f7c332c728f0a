"""The plastic's coat (``lumimvs.render.coat``): its quadratures against closed forms, its table
against the quadrature, the BRDF against Mitsuba's ``roughplastic`` and the fast paths against the
reference."""

import numpy as np
import pytest
from helpers import random_points
from test_lumitexel import fast_tolerance, rel_error

from lumimvs.render import render_lumitexels
from lumimvs.render.coat import ALPHA_GRID, ETA_GRID, albedo_direct, coat_rows, internal_reflectance_direct
from lumimvs.render.fresnel import Fresnel
from lumimvs.render.ggx import fresnel_dielectric, ggx_brdf, row_at
from lumimvs.render.lumitexel import render_diffuse_specular
from lumimvs.render.sampling import SamplingConfig, sample_points_with_fresnel
from lumimvs.rig import get_preset

COS = np.array([1.0, 0.9, 0.7, 0.5, 0.3, 0.15])


def test_a_smooth_coat_is_fresnels():
    """At a tiny roughness the coat reflects F and transmits 1 - F, and reflection plus
    transmission is all the light (masking takes nothing from a flat surface)."""
    r = albedo_direct(COS, 0.004, 1.5)
    t = albedo_direct(COS, 0.004, 1.5, transmit=True)
    np.testing.assert_allclose(r, fresnel_dielectric(COS, 1.5), rtol=2e-3)
    np.testing.assert_allclose(t, 1.0 - fresnel_dielectric(COS, 1.5), rtol=2e-3)
    np.testing.assert_allclose(r + t, 1.0, atol=2e-3)
    # from inside, past the critical angle, all is reflected
    np.testing.assert_allclose(albedo_direct(0.3, 0.004, 1 / 1.5), 1.0, atol=2e-3)


def test_masking_takes_light_at_grazing_only():
    r, t = albedo_direct(COS, 0.2, 1.5), albedo_direct(COS, 0.2, 1.5, transmit=True)
    assert abs(r[0] + t[0] - 1.0) < 5e-3
    assert np.all(np.diff(r + t) < 1e-9) and r[-1] + t[-1] < 0.97  # less and less reaches either side


def test_internal_reflectance_of_a_smooth_coat():
    """The closed form's check: 1 - (1 - F_dr,ext) / eta^2, with F_dr,ext the cosine-weighted
    Fresnel reflectance from outside (0.596 at eta = 1.5, as in the literature)."""
    x, w = np.polynomial.legendre.leggauss(200)
    c, w = 0.5 * (x + 1), 0.5 * w
    for eta in (1.3, 1.5, 1.8):
        ext = np.sum(2 * c * w * fresnel_dielectric(c, eta))
        want = 1 - (1 - ext) / eta**2
        assert abs(internal_reflectance_direct(0.004, eta) - want) < 3e-3
    assert abs(internal_reflectance_direct(0.004, 1.5) - 0.596) < 3e-3


def test_the_table_interpolates_the_quadrature(rng):
    alpha = np.exp(rng.uniform(np.log(ALPHA_GRID[0]), np.log(0.5), 12))
    eta = rng.uniform(ETA_GRID[0], ETA_GRID[-1], 12)
    rows, scale = coat_rows(alpha, eta)
    c = rng.uniform(0.02, 1.0, 12)
    want_t = albedo_direct(c, alpha, eta, transmit=True)
    np.testing.assert_allclose(row_at(rows, c), want_t, atol=8e-3, rtol=0)
    np.testing.assert_allclose(scale, 1 / (eta**2 * (1 - internal_reflectance_direct(alpha, eta))), rtol=1e-2)
    with pytest.raises(ValueError, match="coat's index"):
        coat_rows([0.1], [3.0])


def _random_dirs(rng, n):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 0.05
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("alpha,eta", [(0.08, 1.5), (0.25, 1.4)])
def test_a_coated_point_is_mitsubas_rough_plastic(mi, alpha, eta, rng):
    """The whole BRDF against Mitsuba's ``roughplastic`` (GGX, linear). Mitsuba averages the
    internal reflectance over a coarse grid (0.563 against the integral's 0.571 at alpha 0.08),
    which scales its diffuse lobe by a constant: the shape must agree within 1 %, the scale 3 %."""
    bsdf = mi.load_dict({"type": "roughplastic", "distribution": "ggx", "alpha": alpha, "int_ior": eta, "ext_ior": 1.0,
                         "diffuse_reflectance": {"type": "rgb", "value": 0.5}, "nonlinear": False})
    wi, wo = _random_dirs(rng, 300), _random_dirs(rng, 300)
    wo[:100] = np.array([-1, -1, 1]) * wi[:100] + rng.normal(scale=alpha / 2, size=(100, 3))  # near the mirror direction
    wo[:, 2] = np.abs(wo[:, 2]) + 0.05
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)

    def mitsuba_f(a, b):
        si = mi.SurfaceInteraction3f()
        si.wi, si.sh_frame = mi.Vector3f(*a), mi.Frame3f(mi.Vector3f(0, 0, 1))
        return bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(*b))[0] / b[2]

    got = np.array([mitsuba_f(a, b) for a, b in zip(wi, wo)])
    n = len(wi)
    rows, scale = coat_rows(np.full(n, alpha), np.full(n, eta))
    fres = dict(eta=np.full(n, eta), k=np.zeros(n))
    ours = ggx_brdf(wi, wo, 0.5, 1.0, alpha, alpha, **fres, coat=(rows, scale))
    spec = ggx_brdf(wi, wo, 0.0, 1.0, alpha, alpha, **fres)
    diffuse_m, diffuse_o = got - spec, ours - spec
    off_peak = spec < diffuse_o  # elsewhere Mitsuba's float32 difference got - spec is mostly rounding
    assert off_peak.sum() > 150
    ratio = diffuse_m[off_peak] / diffuse_o[off_peak]
    assert abs(np.median(ratio) - 1) < 0.03
    np.testing.assert_allclose(ratio / np.median(ratio), 1.0, atol=0.01)
    # and the specular lobe where it dominates
    peak = spec > 10 * diffuse_o
    assert peak.sum() > 20
    np.testing.assert_allclose(ours[peak], got[peak], rtol=0.03)
    # the plain GGX stand-in is not this material: its diffuse is off by far more
    plain = ggx_brdf(wi, wo, 0.5, 1.0, alpha, alpha, **fres) - spec
    assert np.percentile(np.abs(diffuse_m / plain - 1)[off_peak], 90) > 0.1


def _coated(rng, P):
    """A third plain GGX, a third exact dielectrics, a third coated."""
    kind = rng.integers(3, size=P)
    eta = np.where(kind > 0, rng.uniform(1.3, 1.8, P), 0.0)
    return Fresnel(np.full(P, 0.04), eta, np.zeros(P), kind == 2)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_fast_paths_with_coats_match_reference(backend, rng):
    rig = get_preset("lightstage-lite")
    pts = random_points(rng, 60, channels=3)
    fres = _coated(rng, 60)
    theta = rng.uniform(0, 2 * np.pi, 60)
    ref = render_lumitexels(pts, rig, theta, backend="reference", fresnel=fres)
    fast = render_lumitexels(pts, rig, theta, backend=backend, fresnel=fres)
    assert np.all(rel_error(fast, ref) <= 2 * fast_tolerance(pts))
    # the coat changes the coated points' lumitexels, and only theirs
    bare = Fresnel(fres.f0, fres.eta, fres.k)
    plain = render_lumitexels(pts, rig, theta, backend="reference", fresnel=bare)
    lit = ref.max(axis=(1, 2)) > 0
    assert np.array_equal(plain[~fres.coat], ref[~fres.coat])
    assert np.median(rel_error(plain, ref)[fres.coat & lit]) > 1e-3
    # split: the coat is on the diffuse part
    ds = render_diffuse_specular(pts, rig, theta, fresnel=fres)
    ds_bare = render_diffuse_specular(pts, rig, theta, fresnel=bare)
    np.testing.assert_array_equal(ds[:, 1], ds_bare[:, 1])
    assert not np.allclose(ds[fres.coat & lit, 0], ds_bare[fres.coat & lit, 0])


def test_sampler_draws_coats_on_non_conductors():
    rig = get_preset("lightstage-lite")
    cfg = SamplingConfig(conductor_share=0.2, coat_share=0.5)
    pts, fres = sample_points_with_fresnel(np.random.default_rng(3), 20000, rig, cfg)
    metal = fres.k > 0
    assert abs(fres.coat.mean() - 0.8 * 0.5) < 0.015 and not np.any(fres.coat & metal)
    assert fres.eta[fres.coat].min() >= 1.3 and fres.eta[fres.coat].max() <= 1.8
    # the other options keep their draws: the same points and metals as without coats
    pts0, fres0 = sample_points_with_fresnel(np.random.default_rng(3), 20000, rig, SamplingConfig(conductor_share=0.2))
    np.testing.assert_array_equal(pts.rho_d, pts0.rho_d)
    np.testing.assert_array_equal(fres.k, fres0.k)
    with pytest.raises(ValueError, match="dielectric index"):
        Fresnel(np.full(2, 0.04), np.zeros(2), np.zeros(2), np.ones(2, bool))


def test_sampler_keeps_coats_off_brushed_metals_unless_asked():
    rig = get_preset("lightstage-lite")
    # a brushed metal's rho_d of 2 (outside the other points' range) marks it
    cfg = SamplingConfig(metal_share=0.5, metal_rho_d_range=(2.0, 2.0), coat_share=0.6)
    pts, fres = sample_points_with_fresnel(np.random.default_rng(5), 20000, rig, cfg)
    brushed = pts.rho_d == 2.0
    assert abs(brushed.mean() - 0.5) < 0.015
    assert not np.any(fres.coat & brushed) and abs(fres.coat[~brushed].mean() - 0.6) < 0.02
    assert np.all(fres.eta[brushed] == 0)  # Schlick at 0.04, the brushed-metal prior's Fresnel
    cfg_all = SamplingConfig(metal_share=0.5, metal_rho_d_range=(2.0, 2.0), coat_share=0.6, coat_brushed_metals=True)
    pts1, fres1 = sample_points_with_fresnel(np.random.default_rng(5), 20000, rig, cfg_all)
    assert abs(fres1.coat[brushed].mean() - 0.6) < 0.02
    # the same draws: only the brushed metals' coats differ
    np.testing.assert_array_equal(pts1.rho_d, pts.rho_d)
    np.testing.assert_array_equal(fres1.coat[~brushed], fres.coat[~brushed])
    np.testing.assert_array_equal(fres1.eta[~brushed], fres.eta[~brushed])
