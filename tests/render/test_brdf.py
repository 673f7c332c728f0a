"""The BRDF registry: GGX through the interface, and a second BRDF defined and registered here only.

``Phong`` below is the one-file recipe of docs/architecture.md ("A BRDF"): a normalised isotropic
Blinn-Phong lobe, rendered by the reference, the fused kernel and the torch path without any
change outside this file.
"""

import math

import numba as nb
import numpy as np
import pytest
import torch
from helpers import random_points

from lumimvs.render import SurfacePoints, kernels, render_lumitexels, render_lumitexels_reference
from lumimvs.render.brdf import BRDFS, Brdf, get_brdf, register_brdf, unregister_brdf
from lumimvs.render.fresnel import Fresnel
from lumimvs.render.ggx import ggx_brdf
from lumimvs.render.sampling import SamplingConfig, sample_training_batch
from lumimvs.rig import Camera, LedArray, Rig, Turntable, get_preset


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ---------------------------------------------------------------- the test-only BRDF
@nb.njit(inline="always")
def phong_point(prm, p, ld, uo, vo, co, one, zero):
    rho_s, n = prm[0][p], prm[1][p]
    return False, rho_s * (n + np.float32(2.0)) * np.float32(0.5 / math.pi), n


@nb.njit(inline="always")
def phong_lobe(st, ui, vi, ci, cos_i, hu, hv, hc, cos_d):
    return st[1] * math.exp(st[2] * math.log(max(hc, np.float32(1e-30)))) * cos_i


def phong_exponent(alpha):
    """The Blinn-Phong exponent of a Beckmann roughness, ``2 / alpha^2 - 2``."""
    return 2.0 / alpha**2 - 2.0


@register_brdf
class Phong(Brdf):
    """``rho_d / pi + rho_s (n + 2) / (2 pi) (n . h)^n``, ``n`` from ``alpha_x``."""

    name = "phong-test"
    params = ("rho_s", "exponent")
    numba_point, numba_lobe = phong_point, phong_lobe

    def eval(self, wi, wo, params):
        h = wi + wo
        h = h / ((h * h).sum(-1, keepdims=True) if isinstance(h, np.ndarray) else (h * h).sum(-1, keepdim=True)) ** 0.5
        hz = (h[..., 2] + abs(h[..., 2])) / 2
        n = params["exponent"]
        f = params["rho_d"] / math.pi + params["rho_s"] * (n + 2) / (2 * math.pi) * hz**n
        return f * ((wi[..., 2] > 0) & (wo[..., 2] > 0))

    def point_params(self, points, fresnel=None):
        if fresnel is not None:
            raise ValueError("phong-test takes no Fresnel")
        return {"rho_s": np.asarray(points.rho_s), "exponent": phong_exponent(np.asarray(points.alpha_x))}

    def sample_material(self, rng, k, cfg):
        alpha = np.exp(rng.uniform(*np.log(cfg.alpha_range), size=k))
        rho_d, rho_s = rng.uniform(*cfg.rho_d_range, size=k), rng.uniform(*cfg.rho_s_range, size=k)
        return {"rho_d": rho_d, "rho_s": rho_s, "alpha_x": alpha, "alpha_y": alpha.copy()}, None


@pytest.fixture(scope="module", autouse=True)
def _registered():
    register_brdf(Phong)
    yield
    unregister_brdf(Phong.name)


def one_led_rig(led_pos, eye=(0.0, -300.0, 300.0), intensity=2.0):
    pos = np.array([led_pos], float)
    leds = LedArray(pos, -_unit(pos), np.array([intensity]))  # facing the origin
    K = np.array([[500.0, 0, 255.5], [0, 500, 191.5], [0, 0, 1]])
    return Rig(leds, Camera(512, 384, K, Camera.look_at(eye, (0, 0, 0))), Turntable.uniform(4))


def rel_error(a, b):
    scale = np.abs(b).max(axis=-1, keepdims=True)
    return (np.abs(a - b) / np.where(scale > 0, scale, 1.0)).max()


# ---------------------------------------------------------------- the registry
def test_registry_names_and_errors():
    assert "ggx" in tuple(BRDFS) and "phong-test" in BRDFS
    assert get_brdf() is get_brdf("ggx") is BRDFS["ggx"]
    with pytest.raises(ValueError, match="unknown BRDF 'nope'.*ggx"):
        get_brdf("nope")

    class Other(Brdf):
        name = "ggx"

    with pytest.raises(ValueError, match="already registered"):
        register_brdf(Other)
    with pytest.raises(ValueError, match="takes no Fresnel"):
        render_lumitexels(random_points(np.random.default_rng(0), 2), get_preset("lightstage-lite"), 0.0,
                          brdf="phong-test", fresnel=Fresnel.default(2))


def test_ggx_kernel_is_the_cached_module_kernel():
    assert get_brdf("ggx").kernel() is kernels.lumitexel_kernel
    assert kernels.lumitexel_kernel._cache is not None and type(kernels.lumitexel_kernel._cache).__name__ == "FunctionCache"


# ---------------------------------------------------------------- GGX through the interface
def test_ggx_eval_is_ggx_brdf(rng):
    wi, wo = _unit(rng.normal(size=(500, 3))), _unit(rng.normal(size=(500, 3)))
    rd, rs = rng.uniform(0, 1, 500), rng.uniform(0, 10, 500)
    ax, ay = np.exp(rng.uniform(np.log(0.006), np.log(0.5), (2, 500)))
    eta, k = rng.uniform(0.5, 3.0, 500), rng.uniform(0, 4, 500)
    ggx = get_brdf("ggx")
    params = {"rho_d": rd, "rho_s": rs, "alpha_x": ax, "alpha_y": ay}
    np.testing.assert_array_equal(ggx.eval(wi, wo, params), ggx_brdf(wi, wo, rd, rs, ax, ay))
    exact = {**params, "f0": np.full(500, 0.04), "eta": eta, "k": k}
    np.testing.assert_array_equal(ggx.eval(wi, wo, exact), ggx_brdf(wi, wo, rd, rs, ax, ay, 0.04, eta, k))
    t = {n: torch.tensor(v) for n, v in exact.items()}
    np.testing.assert_allclose(ggx.eval(torch.tensor(wi), torch.tensor(wo), t).numpy(), ggx.eval(wi, wo, exact),
                               rtol=1e-12)


def test_ggx_eval_closed_form():
    n = np.array([0.0, 0, 1])
    ggx = get_brdf("ggx")
    # normal incidence: rho_d / pi + rho_s D(n) F0 G1^2 / 4, D(n) = 1 / (pi ax ay)
    expect = 0.3 / np.pi + 2.0 / (np.pi * 0.1 * 0.2) * 0.04 / 4
    assert ggx.eval(n, n, {"rho_d": 0.3, "rho_s": 2.0, "alpha_x": 0.1, "alpha_y": 0.2}) == pytest.approx(expect)
    # a conductor at normal incidence: F = ((eta - 1)^2 + k^2) / ((eta + 1)^2 + k^2)
    f0 = (0.5**2 + 3.0**2) / (2.5**2 + 3.0**2)
    got = ggx.eval(n, n, {"rho_d": 0.0, "rho_s": 1.0, "alpha_x": 0.1, "alpha_y": 0.1, "f0": 0.04, "eta": 1.5, "k": 3.0})
    assert got == pytest.approx(f0 / (np.pi * 0.01) / 4, rel=1e-12)


def test_ggx_eval_gradcheck():
    rng = np.random.default_rng(7)
    wi = torch.tensor(_unit(rng.normal(size=(6, 3)) + [0, 0, 2]), requires_grad=True)
    wo = torch.tensor(_unit(rng.normal(size=(6, 3)) + [0, 0, 2]), requires_grad=True)
    leaf = lambda lo, hi: torch.tensor(rng.uniform(lo, hi, 6), requires_grad=True)  # noqa: E731
    rs, ax, ay, eta, k = leaf(0.5, 5), leaf(0.1, 0.5), leaf(0.1, 0.5), leaf(1.2, 2.0), leaf(0.0, 3.0)
    ggx = get_brdf("ggx")

    def f(wi, wo, rs, ax, ay, eta, k):
        schlick = ggx.eval(wi, wo, {"rho_d": 0.2, "rho_s": rs, "alpha_x": ax, "alpha_y": ay})
        exact = ggx.eval(wi, wo, {"rho_d": 0.2, "rho_s": rs, "alpha_x": ax, "alpha_y": ay, "f0": 0.04 + 0 * eta,
                                  "eta": eta, "k": k})
        return schlick, exact

    assert torch.autograd.gradcheck(f, (wi, wo, rs, ax, ay, eta, k))


def test_ggx_fast_paths_match_reference_with_fresnel(rng):
    rig = get_preset("lightstage-lite")
    pts = random_points(rng, 32, channels=3, alpha=(0.1, 0.5))
    fres = Fresnel.default(32)
    fres.eta[:16], fres.k[8:16] = rng.uniform(1.2, 2.5, 16), rng.uniform(0, 4, 8)
    fres.f0[16:] = rng.uniform(0.02, 0.9, 16)
    theta = rng.uniform(0, 2 * np.pi, 32)
    ref = render_lumitexels_reference(pts, rig, theta, fresnel=fres, brdf="ggx")
    for backend in ("numba", "torch"):
        assert rel_error(render_lumitexels(pts, rig, theta, backend=backend, fresnel=fres, brdf="ggx"), ref) <= 1e-5


# ---------------------------------------------------------------- the test-only BRDF through every path
@pytest.mark.slow  # compiles the Phong kernel (numba caches no closure)
def test_phong_closed_form_one_led():
    # point at the origin, normal +z; LED at (120, 0, 160) facing it: r = 200, w_i = (0.6, 0, 0.8)
    pts = SurfacePoints(np.zeros((1, 3)), np.array([[0.0, 0, 1]]), np.array([[1.0, 0, 0]]),
                        np.array([0.4]), np.array([3.0]), np.array([0.3]), np.array([0.3]))
    rig = one_led_rig((120.0, 0, 160))
    wi, wo = np.array([0.6, 0, 0.8]), _unit(np.array([0.0, -300, 300]))
    n = phong_exponent(0.3)
    hz = _unit(wi + wo)[2]
    f = 0.4 / np.pi + 3.0 * (n + 2) / (2 * np.pi) * hz**n
    expected = 2.0 * 1.0 * f * 0.8 / 200.0**2
    for backend in ("reference", "numba", "torch"):
        got = render_lumitexels(pts, rig, 0.0, backend=backend, brdf="phong-test")[0, 0]
        assert got == pytest.approx(expected, rel=1e-5), backend
    assert render_lumitexels(pts, rig, 0.0, brdf="ggx")[0, 0] != pytest.approx(expected, rel=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("channels", [None, 3])
def test_phong_fast_paths_match_reference(channels, rng):
    rig = get_preset("lightstage-lite")
    pts = random_points(rng, 40, channels=channels, alpha=(0.15, 0.5))
    theta = rng.uniform(0, 2 * np.pi, 40)
    ref = render_lumitexels(pts, rig, theta, backend="reference", brdf="phong-test")
    assert (ref.max(axis=-1) > 0).sum() > 10
    for backend in ("numba", "torch"):
        assert rel_error(render_lumitexels(pts, rig, theta, backend=backend, brdf="phong-test"), ref) <= 1e-5


@pytest.mark.slow  # compiles the Phong kernel (numba caches no closure)
def test_phong_sampler_hook(rng):
    rig = get_preset("lightstage-lite")
    batch = sample_training_batch(rig, 24, np.random.default_rng(3), SamplingConfig(alpha_range=(0.15, 0.5)),
                                  brdf="phong-test")
    pts = batch.points
    np.testing.assert_array_equal(pts.alpha_x, pts.alpha_y)  # the test BRDF's own sampler drew them
    for v in range(2):
        ref = render_lumitexels(pts, rig, batch.theta[:, v], backend="reference", brdf="phong-test")
        assert rel_error(batch.lumitexels[:, v], ref) <= 1e-5
