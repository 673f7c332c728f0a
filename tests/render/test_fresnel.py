"""Per-point Fresnel (``lumimvs.render.fresnel``): the exact formulas against Mitsuba 3's, Schlick's
limits, and the fused kernel's new option against the readable per-LED formula."""

import numpy as np
import pytest
import torch
from helpers import random_points
from test_lumitexel import fast_tolerance, rel_error

from lumimvs.render import render_lumitexels
from lumimvs.render.fresnel import METALS, Fresnel, metal_channels, normal_reflectance
from lumimvs.render.ggx import (
    F0_DIELECTRIC,
    fresnel_conductor,
    fresnel_dielectric,
    fresnel_reflectance,
    schlick_fresnel,
)
from lumimvs.render.kernels import fresnel_exact
from lumimvs.render.lumitexel import render_diffuse_specular
from lumimvs.rig import get_preset

COS = np.concatenate([np.linspace(0.0, 1.0, 101), [1e-4, 0.003, 0.999]])
OTHER_IORS = [(0.2, 3.0), (1.5, 0.0), (2.5, 0.5), (1.0, 8.0)]


@pytest.mark.parametrize("eta", [1.05, 1.3, 1.5, 1.8, 2.4])
def test_dielectric_matches_mitsuba(mi, eta):
    ours = fresnel_dielectric(COS, eta)
    theirs = np.array([mi.fresnel(float(c), float(eta))[0] for c in COS])
    np.testing.assert_allclose(ours, theirs, rtol=2e-5, atol=1e-7)


def test_conductor_matches_mitsuba(mi):
    import drjit as dr

    for eta, k in [tuple(v) for v in metal_channels()] + OTHER_IORS:
        ours = fresnel_conductor(COS, eta, k)
        theirs = np.array([mi.fresnel_conductor(float(c), dr.scalar.Complex2f(eta, k)) for c in COS])
        np.testing.assert_allclose(ours, theirs, rtol=2e-5, atol=1e-7, err_msg=f"eta {eta}, k {k}")


def test_metal_table_is_mitsubas_conductor_data(mi):
    for name, (eta, k) in METALS.items():
        params = mi.traverse(mi.load_dict({"type": "conductor", "material": name}))
        np.testing.assert_allclose(eta, list(params["eta.value"]), rtol=1e-5, err_msg=name)
        np.testing.assert_allclose(k, list(params["k.value"]), rtol=1e-5, err_msg=name)


def test_exact_fresnel_closed_forms():
    # a conductor with k = 0 is the dielectric; both are 1 at grazing and the normal reflectance at 0 deg
    for eta in (1.3, 1.5, 1.8):
        np.testing.assert_allclose(fresnel_conductor(COS, eta, 0.0), fresnel_dielectric(COS, eta), rtol=1e-12, atol=1e-15)
    for eta, k in OTHER_IORS[:3] + [tuple(v) for v in metal_channels()]:
        assert fresnel_conductor(np.array([1.0]), eta, k)[0] == pytest.approx(normal_reflectance(eta, k), rel=1e-12)
        assert fresnel_conductor(np.array([0.0]), eta, k)[0] == pytest.approx(1.0, abs=1e-12)
    assert normal_reflectance(1.5) == pytest.approx(F0_DIELECTRIC)  # the paper's F0 is IOR 1.5's
    assert fresnel_dielectric(np.array([0.3]), 1 / 1.5)[0] == 1.0  # total internal reflection
    # aluminium reflects ~0.9 at normal incidence in every channel
    assert np.all((normal_reflectance(*METALS["Al"]) > 0.85) & (normal_reflectance(*METALS["Al"]) < 0.95))


def test_schlick_limits_and_selection():
    np.testing.assert_array_equal(schlick_fresnel(COS, 1.0), np.ones_like(COS))
    np.testing.assert_array_equal(schlick_fresnel(COS, np.full_like(COS, F0_DIELECTRIC)), schlick_fresnel(COS))
    eta = np.array([0.0, 1.5, 0.0, 0.9])
    k = np.array([0.0, 0.0, 0.0, 6.3])
    f0 = np.array([0.04, 0.04, 0.9, 0.04])
    c = np.array([0.7, 0.7, 0.2, 0.4])
    want = [schlick_fresnel(0.7), fresnel_dielectric(0.7, 1.5), schlick_fresnel(0.2, 0.9), fresnel_conductor(0.4, 0.9, 6.3)]
    np.testing.assert_allclose(fresnel_reflectance(c, f0, eta, k), want, rtol=1e-12)
    t = fresnel_reflectance(*(torch.tensor(a) for a in (c, f0, eta, k))).numpy()
    np.testing.assert_allclose(t, want, rtol=1e-12)


def test_kernel_fresnel_equals_the_readable_formula():
    c = COS.astype(np.float32)
    for eta, k in [tuple(v) for v in metal_channels()] + OTHER_IORS + [(1.3, 0.0), (1.8, 0.0)]:
        got = np.array([fresnel_exact(x, np.float32(eta), np.float32(k)) for x in c])
        np.testing.assert_allclose(got, fresnel_conductor(c.astype(np.float64), eta, k), rtol=2e-5, atol=1e-6)


def _mixed_fresnel(rng, P):
    """Every kind at once: Schlick at random F0, exact dielectrics, metals."""
    kind = rng.integers(3, size=P)
    metals = metal_channels()[rng.integers(len(metal_channels()), size=P)]
    f0 = rng.uniform(0.0, 1.0, P)
    eta = np.select([kind == 1, kind == 2], [rng.uniform(1.3, 1.8, P), metals[:, 0]], 0.0)
    return Fresnel(f0, eta, np.where(kind == 2, metals[:, 1], 0.0))


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_fast_paths_with_fresnel_match_reference(backend, rng):
    rig = get_preset("lightstage-lite")
    pts = random_points(rng, 60)
    fres = _mixed_fresnel(rng, 60)
    theta = rng.uniform(0, 2 * np.pi, 60)
    ref = render_lumitexels(pts, rig, theta, backend="reference", fresnel=fres)
    fast = render_lumitexels(pts, rig, theta, backend=backend, fresnel=fres)
    assert (ref.max(axis=1) > 0).sum() > 10
    # twice the paper's tolerance: with F0 up to 1 the specular peak, where float32 rounding of the
    # half vector matters, is the whole lumitexel's maximum more often
    err = rel_error(fast, ref)
    assert np.all(err <= 2 * fast_tolerance(pts)), (err.max(), fast_tolerance(pts)[np.argmax(err)])
    # and the option changes the lumitexels (the metals' by far)
    plain = render_lumitexels(pts, rig, theta, backend="reference")
    lit = ref.max(axis=1) > 0
    assert np.median(rel_error(plain, ref)[lit & (fres.k > 0)]) > 0.5


def test_default_fresnel_is_the_old_kernels_value(rng):
    """A per-point F0 of 0.04 gives the paper's lumitexels; F0 = 1 gives the Fresnel-free specular term."""
    rig = get_preset("lightstage-lite")
    pts = random_points(rng, 40, channels=3)
    theta = rng.uniform(0, 2 * np.pi, 40)
    old = render_lumitexels(pts, rig, theta)
    np.testing.assert_allclose(render_lumitexels(pts, rig, theta, fresnel=Fresnel.default(40)), old, rtol=1e-6, atol=0)
    ones = Fresnel.schlick(np.ones(40))
    err = rel_error(render_lumitexels(pts, rig, theta, fresnel=ones),
                    render_lumitexels(pts, rig, theta, backend="reference", fresnel=ones))
    assert np.all(err <= fast_tolerance(pts))


def test_split_render_with_fresnel(rng):
    rig = get_preset("lightstage-lite")
    pts = random_points(rng, 30, channels=3)
    fres = _mixed_fresnel(rng, 30)
    ds = render_diffuse_specular(pts, rig, 0.4, fresnel=fres)
    rgb = render_lumitexels(pts, rig, 0.4, fresnel=fres)
    rebuilt = pts.rho_d[:, :, None] / np.pi * ds[:, None, 0] + ds[:, None, 1]
    np.testing.assert_allclose(rebuilt, rgb, rtol=1e-5, atol=1e-7 * np.abs(rgb).max())
    with pytest.raises(ValueError, match="fresnel has"):
        render_lumitexels(pts, rig, 0.4, fresnel=fres.take(np.arange(3)))
