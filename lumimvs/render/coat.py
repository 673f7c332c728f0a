"""A rough dielectric coat over a diffuse base (a plastic), the coat's share of the GGX BRDF.

Light reaches a coated point's diffuse base through the coat and leaves through it again. The
coat reflects part of the light arriving at ``cos = c`` into its own GGX lobe (the specular term,
with the coat's exact Fresnel) and refracts the share ``T(c)`` to the base; light scattered by the
base meets the coat from inside, where it reflects the share ``F_dr`` of uniformly diffuse light
back to the base. Summed over those bounces in the linear form (the one Mitsuba's
``roughplastic`` uses by default), ``rho_d / pi`` becomes

    rho_d / pi * T(cos_i) T(cos_o) / (eta^2 (1 - F_dr))

``T`` is the directional transmittance of the coat's rough microfacet interface and ``F_dr = int
2 c E_inside(c) dc`` the cosine-weighted reflectance from inside (index ``1 / eta``), both by
quadrature (``albedo_direct``) with the point's roughness ``sqrt(alpha_x alpha_y)``. A smooth coat
has ``T = 1 - F``, ``F`` the Fresnel reflectance. The renderers read ``T`` and ``F_dr`` from
tables over ``(sqrt cos, alpha, eta)`` computed once (``coat_rows``), which
``tests/render/test_coat.py`` checks against the direct quadrature, and the whole BRDF against
Mitsuba's ``roughplastic`` (``docs/results.md``, "Plastics in the generator").
"""

from __future__ import annotations

import functools

import numpy as np

from lumimvs.render.ggx import fresnel_dielectric

N_COS = 33
"""Nodes of a point's transmittance row, uniform in ``sqrt(cos)`` over [0, 1]: dense towards
grazing, where a smooth coat's transmittance bends."""
ALPHA_GRID = np.geomspace(0.004, 0.7, 16)
"""Roughness nodes of the table (log-spaced; a roughness outside is clamped)."""
ETA_GRID = np.linspace(1.2, 2.0, 9)
"""Coat index nodes of the table (a coat index outside is refused)."""


def albedo_direct(cos_i, alpha, eta, transmit: bool = False, n_u: int = 48, n_phi: int = 48) -> np.ndarray:
    """The share of light arriving at ``cos_i`` that an isotropic GGX dielectric interface of
    roughness ``alpha`` and relative index ``eta`` reflects (``E``), or with ``transmit`` refracts
    (``T``), into the other side's hemisphere; separable Smith masking, so at grazing light both
    lose what masking takes (float64, the inputs broadcast). Half vectors ``h`` are drawn by the
    distribution's own ``D(h) cos_h`` measure (Gauss-Legendre in its CDF, uniform in azimuth): the
    share is the mean of ``F' G1(w_i) G1(w_o) (w_i . h) / (cos_i cos_h)``, ``F'`` the Fresnel
    reflectance ``F(w_i . h)`` or ``1 - F``, ``w_o`` the mirrored or refracted direction."""
    c, a, e = np.broadcast_arrays(*(np.asarray(x, np.float64) for x in (cos_i, alpha, eta)))
    c = np.clip(c, 1e-6, 1.0)[..., None, None]
    a, e = a[..., None, None], e[..., None, None]
    x, wu = np.polynomial.legendre.leggauss(n_u)
    u, wu = 0.5 * (x + 1.0), 0.5 * wu
    phi = (np.arange(n_phi) + 0.5) * (2 * np.pi / n_phi)
    tan_h = a * np.sqrt(u / (1.0 - u))[:, None]
    cos_h = 1.0 / np.sqrt(1.0 + tan_h**2)
    d = np.sqrt(1.0 - c**2) * tan_h * cos_h * np.cos(phi) + c * cos_h  # w_i . h with w_i = (s, 0, c)
    if transmit:  # refracted: w_t = -w_i / eta + (d / eta - cos_t) h, below the surface
        cos_t2 = 1.0 - (1.0 - d * d) / (e * e)
        out_z = c / e - (d / e - np.sqrt(np.maximum(cos_t2, 0.0))) * cos_h
        ok = (d > 0) & (cos_t2 > 0) & (out_z > 0)
    else:
        out_z = 2.0 * d * cos_h - c
        ok = (d > 0) & (out_z > 0)

    def g1(z):
        return 2.0 * z / (z + np.sqrt(z * z * (1.0 - a * a) + a * a))

    safe_d, safe_z = np.where(ok, d, 1.0), np.where(ok, out_z, 1.0)
    fres = fresnel_dielectric(safe_d, e)
    val = (1.0 - fres if transmit else fres) * g1(c) * g1(safe_z) * safe_d / (c * cos_h)
    return (np.where(ok, val, 0.0) * wu[:, None]).sum((-1, -2)) / n_phi


def internal_reflectance_direct(alpha, eta, n: int = 24) -> np.ndarray:
    """``F_dr``: the share of uniformly diffuse light inside the coat that it reflects back in,
    ``int_0^1 2 c E(c, alpha, 1 / eta) dc`` (Gauss-Legendre with ``n`` nodes on each side of the
    critical angle, where total internal reflection sets in and ``E`` has a kink)."""
    a, e = np.broadcast_arrays(np.asarray(alpha, np.float64), np.asarray(eta, np.float64))
    x, w = np.polynomial.legendre.leggauss(n)
    crit = np.sqrt(1.0 - 1.0 / e**2)[..., None]
    lo, hi = 0.5 * (x + 1.0) * crit, crit + 0.5 * (x + 1.0) * (1.0 - crit)
    c, w = np.concatenate([lo, hi], -1), np.concatenate([0.5 * w * crit, 0.5 * w * (1.0 - crit)], -1)
    inside = albedo_direct(c, a[..., None], 1.0 / e[..., None])
    return (2.0 * c * w * inside).sum(-1)


@functools.lru_cache(maxsize=1)
def _tables() -> tuple[np.ndarray, np.ndarray]:
    """``(T (alpha, eta, cos), F_dr (alpha, eta))`` on the grids (a few seconds, once per process)."""
    cos = np.linspace(0.0, 1.0, N_COS) ** 2
    ext = albedo_direct(cos[None, None], ALPHA_GRID[:, None, None], ETA_GRID[None, :, None], transmit=True)
    internal = internal_reflectance_direct(ALPHA_GRID[:, None], ETA_GRID[None, :])
    return ext, internal


def _bilinear(table: np.ndarray, alpha, eta) -> np.ndarray:
    """``table (alpha, eta, ...)`` at per-point ``alpha, eta (P,)``: linear in log alpha and eta."""
    la = np.interp(np.log(np.clip(alpha, ALPHA_GRID[0], ALPHA_GRID[-1])), np.log(ALPHA_GRID),
                   np.arange(len(ALPHA_GRID)))
    le = np.interp(eta, ETA_GRID, np.arange(len(ETA_GRID)))
    ia, ie = np.minimum(la.astype(int), len(ALPHA_GRID) - 2), np.minimum(le.astype(int), len(ETA_GRID) - 2)
    fa, fe = la - ia, le - ie
    extra = (None,) * (table.ndim - 2)
    fa, fe = fa[(slice(None), *extra)], fe[(slice(None), *extra)]
    return ((1 - fa) * (1 - fe) * table[ia, ie] + fa * (1 - fe) * table[ia + 1, ie]
            + (1 - fa) * fe * table[ia, ie + 1] + fa * fe * table[ia + 1, ie + 1])


def coat_rows(alpha, eta) -> tuple[np.ndarray, np.ndarray]:
    """Per coated point of roughness ``alpha`` and index ``eta`` (``(P,)`` each): its transmittance
    row ``T`` over the ``N_COS`` nodes ``(P, N_COS)`` and its scale ``1 / (eta^2
    (1 - F_dr))`` ``(P,)``, both float64."""
    alpha, eta = np.asarray(alpha, np.float64), np.asarray(eta, np.float64)
    if np.any((eta < ETA_GRID[0]) | (eta > ETA_GRID[-1])):
        raise ValueError(f"a coat's index must lie in [{ETA_GRID[0]}, {ETA_GRID[-1]}]")
    ext, internal = _tables()
    return _bilinear(ext, alpha, eta), 1.0 / (eta**2 * (1.0 - _bilinear(internal, alpha, eta)))
