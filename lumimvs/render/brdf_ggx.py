"""The paper's BRDF, anisotropic GGX with a per-point Fresnel, as the registry's ``"ggx"``.

Its formula is ``lumimvs.render.ggx.ggx_brdf``, its kernel functions the ``ggx_*`` of
``lumimvs.render.kernels`` (kept there so that numba's disk cache of the
kernel follows their edits), its Fresnel ``lumimvs.render.fresnel.Fresnel``, and its sampler the
generator of DESIGN.md ("Samples") with the material options of ``SamplingConfig``.
"""

from __future__ import annotations

import numpy as np

from lumimvs.render import kernels
from lumimvs.render.brdf import Brdf, register_brdf
from lumimvs.render.coat import N_COS, coat_rows
from lumimvs.render.fresnel import Fresnel, metal_channels, normal_reflectance
from lumimvs.render.ggx import ggx_brdf

FRESNEL_PARAMS = ("f0", "eta", "k")
"""The ``Fresnel`` fields, passed to ``eval`` only for points that have one, with the coat's
``coat_rows``, ``coat_scale`` (0: no coat)."""


@register_brdf
class Ggx(Brdf):
    """Anisotropic GGX plus Lambert: ``rho_s``, roughness ``alpha_x`` along the tangent and
    ``alpha_y`` along the bitangent, and optionally a ``Fresnel`` (default Schlick at 0.04), which
    may put a dielectric coat over the diffuse base."""

    name = "ggx"
    params = ("rho_s", "alpha_x", "alpha_y")
    numba_load, numba_point, numba_lobe = kernels.ggx_load, kernels.ggx_point, kernels.ggx_lobe
    numba_post_load, numba_post = kernels.ggx_post_load, kernels.ggx_post

    def eval(self, wi, wo, params):
        fres = {f: params[f] for f in FRESNEL_PARAMS if f in params}
        if "coat_scale" in params:
            fres["coat"] = (params["coat_rows"], params["coat_scale"])
            fres["correlated"] = params["correlated"] > 0
        return ggx_brdf(wi, wo, params["rho_d"], params["rho_s"], params["alpha_x"], params["alpha_y"], **fres)

    def point_params(self, points, fresnel=None):
        out = {p: np.asarray(getattr(points, p)) for p in self.params}
        if fresnel is not None:
            if len(fresnel) != len(points):
                raise ValueError(f"fresnel has {len(fresnel)} points, the points {len(points)}")
            out.update((f, getattr(fresnel, f)) for f in FRESNEL_PARAMS)
            out["correlated"] = fresnel.correlated.astype(np.float64)
            out["coat_rows"], out["coat_scale"] = np.zeros((len(points), N_COS)), np.zeros(len(points))
            c = np.flatnonzero(fresnel.coat)
            if len(c):
                alpha = np.sqrt(np.asarray(points.alpha_x)[c] * np.asarray(points.alpha_y)[c])
                out["coat_rows"][c], out["coat_scale"][c] = coat_rows(alpha, fresnel.eta[c])
        return out

    def kernel_params(self, points, fresnel=None):
        """``(rho_s, alpha_x, alpha_y, f0 (P,), ior (P, 5), rows (P, N_COS))``, ``ior`` a point's
        ``(eta, k, coat_scale, correlated, schlick)`` and ``rows`` its coat's transmittance; ``f0``,
        ``ior`` and ``rows`` empty without a Fresnel. A point with height-correlated masking and
        Schlick's F gets ``eta = 1`` and ``schlick = 1``: the kernel's second pass runs where
        ``eta > 0`` and then takes Schlick's F with ``f0``."""
        f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
        cols = self.point_params(points, fresnel)
        own = tuple(f32(cols[p]) for p in self.params)
        if fresnel is None:
            return (*own, np.zeros(0, np.float32), np.zeros((0, 5), np.float32), np.zeros((0, N_COS), np.float32))
        schlick = (cols["eta"] <= 0) & (cols["correlated"] > 0)
        eta = np.where(schlick, 1.0, cols["eta"])
        ior = np.stack([eta, cols["k"], cols["coat_scale"], cols["correlated"], schlick.astype(np.float64)], -1)
        return (*own, f32(cols["f0"]), f32(ior), f32(cols["coat_rows"]))

    def kernel(self):
        return kernels.lumitexel_kernel  # the module's instance: compiled from the same functions, cached on disk

    def kernel_for(self, prm):
        """``lumitexel_kernel_masked`` where a point has height-correlated masking, else the paper's kernel."""
        ior = prm[4]
        return kernels.lumitexel_kernel_masked if ior.shape[0] and (ior[:, 3] > 0).any() else self.kernel()

    def sample_material(self, rng, k, cfg):
        """The generator's materials: ``alpha_x, alpha_y`` log-uniform in ``cfg.alpha_range`` (pairs
        with both above ``alpha_reject_above`` redrawn), ``rho_d``, ``rho_s`` uniform, then the
        brushed metals and the Fresnel options (each drawn only when on, so that the paper's
        generator keeps its random stream)."""
        log_lo, log_hi = np.log(cfg.alpha_range[0]), np.log(cfg.alpha_range[1])
        alpha = np.exp(rng.uniform(log_lo, log_hi, size=(k, 2)))
        while True:
            bad = np.all(alpha > cfg.alpha_reject_above, axis=1)
            if not bad.any():
                break
            alpha[bad] = np.exp(rng.uniform(log_lo, log_hi, size=(int(bad.sum()), 2)))
        rho_d, rho_s = rng.uniform(*cfg.rho_d_range, size=k), rng.uniform(*cfg.rho_s_range, size=k)
        brushed = np.zeros(k, bool)
        if cfg.metal_share > 0:
            brushed = rng.random(k) < cfg.metal_share
            m = np.flatnonzero(brushed)
            rho_d[m] = rng.uniform(*cfg.metal_rho_d_range, size=len(m))
            rho_s[m] = rng.uniform(*cfg.metal_rho_s_range, size=len(m))
            for col, (lo_a, hi_a) in enumerate((cfg.metal_alpha_x_range, cfg.metal_alpha_y_range)):
                alpha[m, col] = np.exp(rng.uniform(np.log(lo_a), np.log(hi_a), size=len(m)))
        fresnel = None
        if cfg.conductor_share > 0 or cfg.exact_dielectric_share > 0 or cfg.coat_share > 0 or cfg.correlated_masking_share > 0:
            fresnel = draw_fresnel(rng, cfg, rho_d, rho_s, alpha, brushed)
        return {"rho_d": rho_d, "rho_s": rho_s, "alpha_x": alpha[:, 0], "alpha_y": alpha[:, 1]}, fresnel


def draw_fresnel(rng: np.random.Generator, cfg, rho_d, rho_s, alpha, brushed) -> Fresnel:
    """The Fresnel options of ``cfg`` (a ``SamplingConfig``): redraw a share of the materials
    ``rho_d, rho_s (k,)``, ``alpha (k, 2)`` as conductors (in place), give a share of the others an
    exact dielectric, a share of those neither conductors nor brushed metals (``brushed (k,)``
    bool, unless ``cfg.coat_brushed_metals``) a dielectric coat, and a share of all
    height-correlated masking."""
    if cfg.conductor_fresnel not in ("exact", "schlick"):
        raise ValueError(f"conductor_fresnel must be 'exact' or 'schlick', got {cfg.conductor_fresnel!r}")
    k = len(rho_d)
    fresnel = Fresnel.default(k)
    metal = rng.random(k) < cfg.conductor_share
    c = np.flatnonzero(metal)
    eta, kap = metal_channels()[rng.integers(len(metal_channels()), size=len(c))].T
    if cfg.conductor_fresnel == "exact":
        fresnel.eta[c], fresnel.k[c] = eta, kap
    else:
        fresnel.f0[c] = normal_reflectance(eta, kap)
    rho_d[c] = rng.uniform(*cfg.conductor_rho_d_range, size=len(c))
    rho_s[c] = rng.uniform(*cfg.conductor_rho_s_range, size=len(c))
    if cfg.conductor_alpha_range is not None:
        lo_a, hi_a = np.log(cfg.conductor_alpha_range)
        alpha[c] = np.exp(rng.uniform(lo_a, hi_a, size=(len(c), 2)))
    d = np.flatnonzero(~metal & (rng.random(k) < cfg.exact_dielectric_share))
    fresnel.eta[d] = rng.uniform(*cfg.dielectric_ior_range, size=len(d))
    if cfg.coat_share > 0:  # drawn last, and only when on: the other options keep their streams
        plastic = ~metal & (rng.random(k) < cfg.coat_share)
        ior = rng.uniform(*cfg.dielectric_ior_range, size=int(plastic.sum()))
        if not cfg.coat_brushed_metals:  # the same draws either way
            ior, plastic = ior[~brushed[plastic]], plastic & ~brushed
        fresnel.eta[plastic], fresnel.coat[plastic] = ior, True
    if cfg.correlated_masking_share > 0:
        fresnel.correlated[:] = rng.random(k) < cfg.correlated_masking_share
    return fresnel
