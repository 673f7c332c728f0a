"""Anisotropic GGX microfacet BRDF plus Lambert, written once for numpy and torch arrays.

Directions are unit vectors ``(..., 3)`` in the local shading frame (tangent, bitangent, normal):
``z`` is the normal and ``x`` the direction of roughness ``alpha_x``. The model (DESIGN.md):

    f(w_i, w_o) = rho_d / pi + rho_s * D(h) * F(w_i . h) * G(w_i, w_o) / (4 cos_i cos_o)

with the anisotropic GGX distribution D, Schlick's Fresnel with F0 = 0.04 and the separable
Smith masking-shadowing G = G1(w_i) G1(w_o); zero where ``cos_i <= 0`` or ``cos_o <= 0``.
The masking may instead be height-correlated (``smith_g2_correlated``), per point.
Optionally F is per point (``fresnel_reflectance``): Schlick's with another F0, or the exact
reflectance of a dielectric or a conductor (``lumimvs.render.fresnel``). A coated point (a
plastic: a rough dielectric coat of index ``eta`` over its diffuse base) sends its diffuse light
through the coat twice (``lumimvs.render.coat``).
These functions are the readable definition; ``lumimvs.render.kernels`` fuses the same algebra.
"""

from __future__ import annotations

import math

import numpy as np

F0_DIELECTRIC = 0.04


def _sqrt(x):
    return x.sqrt() if hasattr(x, "sqrt") and not isinstance(x, np.ndarray) else np.sqrt(x)


def _zero_unless(cond, x):
    """``x`` where ``cond`` holds, else 0 (also where ``x`` is inf or NaN there)."""
    if isinstance(x, np.ndarray) or np.isscalar(x):
        return np.where(cond, x, 0.0)
    import torch

    return torch.where(cond, x, torch.zeros_like(x))


def _where(cond, a, b):
    if isinstance(cond, np.ndarray) or np.isscalar(cond):
        return np.where(cond, a, b)
    import torch

    return torch.where(cond, a, b)


def _max0(x):
    return np.maximum(x, 0.0) if isinstance(x, np.ndarray) or np.isscalar(x) else x.clamp(min=0.0)


def _sum_last(x):
    return x.sum(-1, keepdims=True) if isinstance(x, np.ndarray) else x.sum(-1, keepdim=True)


def ggx_ndf(h, alpha_x, alpha_y):
    """Anisotropic GGX normal distribution ``D(h)`` for unit half vectors ``h (..., 3)``.

    ``D = 1 / (pi ax ay ((hx/ax)^2 + (hy/ay)^2 + hz^2)^2)`` for ``hz > 0``, else 0. It is
    normalised so that the integral of ``D(h) (n . h)`` over the hemisphere is 1.
    """
    hx, hy, hz = h[..., 0], h[..., 1], h[..., 2]
    q = (hx / alpha_x) ** 2 + (hy / alpha_y) ** 2 + hz**2
    d = 1.0 / (math.pi * alpha_x * alpha_y * q**2)
    return _zero_unless(hz > 0, d)


def smith_g1(w, alpha_x, alpha_y):
    """Smith masking ``G1(w) = 2 wz / (wz + sqrt(wz^2 + ax^2 wx^2 + ay^2 wy^2))``, 0 for ``wz <= 0``."""
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    g = 2.0 * wz / (wz + _sqrt(wz**2 + (alpha_x * wx) ** 2 + (alpha_y * wy) ** 2))
    return _zero_unless(wz > 0, g)


def smith_lambda(w, alpha_x, alpha_y):
    """Smith's ``Lambda(w) = (sqrt(1 + (ax^2 wx^2 + ay^2 wy^2) / wz^2) - 1) / 2`` of GGX, for
    ``wz > 0``: ``G1 = 1 / (1 + Lambda)``."""
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    return 0.5 * (_sqrt(1.0 + ((alpha_x * wx) ** 2 + (alpha_y * wy) ** 2) / wz**2) - 1.0)


def smith_g2_correlated(wi, wo, alpha_x, alpha_y):
    """Height-correlated Smith masking-shadowing ``G2 = 1 / (1 + Lambda(w_i) + Lambda(w_o))``
    (the two directions see the same heights of the microsurface), 0 unless both ``wz > 0``;
    at least the separable ``G1(w_i) G1(w_o)``."""
    ok = (wi[..., 2] > 0) & (wo[..., 2] > 0)
    wi_s, wo_s = (_where(ok[..., None], w, 0.0 * w + _up(w)) for w in (wi, wo))
    g = 1.0 / (1.0 + smith_lambda(wi_s, alpha_x, alpha_y) + smith_lambda(wo_s, alpha_x, alpha_y))
    return _zero_unless(ok, g)


def _up(w):
    """The unit normal ``(0, 0, 1)`` shaped like ``w`` (numpy or torch)."""
    up = 0.0 * w
    up[..., 2] = 1.0
    return up


def schlick_fresnel(cos_d, f0=F0_DIELECTRIC):
    """Schlick's approximation ``F = F0 + (1 - F0) (1 - cos_d)^5``, ``cos_d = w_i . h``; ``f0`` per point or one."""
    return f0 + (1.0 - f0) * (1.0 - cos_d) ** 5


def fresnel_dielectric(cos_d, eta):
    """Exact unpolarised reflectance of a dielectric of relative IOR ``eta``, light arriving from
    outside at ``cos_d = w_i . h`` in [0, 1]: the mean of the squared s and p amplitudes
    ``(c - eta c_t) / (c + eta c_t)`` and ``(eta c - c_t) / (eta c + c_t)``; 1 under total
    internal reflection (``eta < 1``)."""
    sin2_t = (1.0 - cos_d**2) / eta**2
    cos_t = _sqrt(_max0(1.0 - sin2_t))
    rs = (cos_d - eta * cos_t) / (cos_d + eta * cos_t)
    rp = (eta * cos_d - cos_t) / (eta * cos_d + cos_t)
    return _where(sin2_t >= 1.0, 1.0, 0.5 * (rs**2 + rp**2))


def fresnel_conductor(cos_d, eta, k):
    """Exact unpolarised reflectance of complex IOR ``eta + i k`` at ``cos_d`` in [0, 1].

    With ``a^2 + b^2 = |eta^2 - k^2 - sin^2 + 2 i eta k|`` and ``a^2 = (a^2 + b^2 + eta^2 - k^2 -
    sin^2) / 2``: ``R_s = (a^2 + b^2 + cos^2 - 2 a cos) / (... + 2 a cos)``, ``R_p = R_s (
    (a^2 + b^2) cos^2 + sin^4 - 2 a cos sin^2) / (... + 2 a cos sin^2)``, ``F = (R_s + R_p) / 2``.
    The dielectric's when ``k = 0``.
    """
    cos2 = cos_d**2
    sin2 = 1.0 - cos2
    t1 = eta**2 - k**2 - sin2
    a2b2 = _sqrt(t1**2 + 4.0 * eta**2 * k**2)
    a = _sqrt(_max0(0.5 * (a2b2 + t1)))
    s1, s2 = a2b2 + cos2, 2.0 * a * cos_d
    rs = (s1 - s2) / (s1 + s2)
    p1, p2 = a2b2 * cos2 + sin2**2, s2 * sin2
    rp = rs * (p1 - p2) / (p1 + p2)
    return 0.5 * (rs + rp)


def fresnel_reflectance(cos_d, f0=F0_DIELECTRIC, eta=None, k=None):
    """The per-point Fresnel of ``lumimvs.render.fresnel.Fresnel``: Schlick's with ``f0`` where
    ``eta`` is ``None`` or 0, else ``fresnel_conductor(cos_d, eta, k)`` (``k`` ``None``: 0)."""
    schlick = schlick_fresnel(cos_d, f0)
    if eta is None:
        return schlick
    k = 0.0 * eta if k is None else k
    safe = _where(eta > 0, eta, 1.0 + 0.0 * eta)
    return _where(eta > 0, fresnel_conductor(cos_d, safe, k), schlick)


def row_at(row, c):
    """A coat's transmittance rows ``row (..., N)`` (``lumimvs.render.coat.coat_rows``, nodes
    uniform in ``sqrt(cos)``) at ``cos = c (...)`` clamped to [0, 1], linear in ``sqrt(cos)``
    (numpy or torch; ``row`` broadcasts against ``c``)."""
    n = row.shape[-1] - 1
    if isinstance(c, np.ndarray) or np.isscalar(c):
        x = np.sqrt(np.clip(c, 0.0, 1.0)) * n
        i = np.minimum(x.astype(int), n - 1)
        row = np.broadcast_to(row, np.shape(x) + row.shape[-1:])
        lo, hi = np.take_along_axis(row, i[..., None], -1)[..., 0], np.take_along_axis(row, i[..., None] + 1, -1)[..., 0]
    else:
        import torch

        x = c.clamp(0.0, 1.0).sqrt() * n
        i = x.long().clamp(max=n - 1)
        row = row.expand(*x.shape, row.shape[-1])
        lo, hi = torch.gather(row, -1, i[..., None])[..., 0], torch.gather(row, -1, i[..., None] + 1)[..., 0]
    f = x - i
    return lo * (1 - f) + hi * f


def coat_diffuse(cos_i, cos_o, rows, scale):
    """The factor of ``rho_d / pi`` of a coated point, ``scale T(cos_i) T(cos_o)``, from its
    transmittance rows and scale (``lumimvs.render.coat.coat_rows``) where ``scale > 0``; 1 (no
    coat) where it is 0 (numpy or torch)."""
    t = scale * row_at(rows, cos_i) * row_at(rows, cos_o)
    if isinstance(t, np.ndarray) or np.isscalar(t):
        return np.where(scale > 0, t, 1.0)
    import torch

    return torch.where(scale > 0, t, torch.ones_like(t))


def ggx_brdf(wi, wo, rho_d, rho_s, alpha_x, alpha_y, f0=F0_DIELECTRIC, eta=None, k=None, coat=None, correlated=None):
    """The BRDF ``f(w_i, w_o)`` (1/sr) for local unit directions ``wi, wo (..., 3)``.

    Material parameters broadcast against ``wi[..., 0]``; ``f0, eta, k``: the Fresnel of
    ``fresnel_reflectance`` (default Schlick at ``F0 = 0.04``, the paper's); ``coat``: per point
    the pair ``(rows, scale)`` of ``lumimvs.render.coat.coat_rows`` (scale 0: no coat), ``None``
    where no point has one; ``correlated``: per point, height-correlated masking
    (``smith_g2_correlated``) where true, else the separable ``G1 G1`` (``None``: everywhere).
    """
    cos_i, cos_o = wi[..., 2], wo[..., 2]
    h = wi + wo
    h = h / _sqrt(_sum_last(h * h))
    cos_d = (wi * h).sum(-1)
    fres = fresnel_reflectance(cos_d, f0, eta, k)
    g = smith_g1(wi, alpha_x, alpha_y) * smith_g1(wo, alpha_x, alpha_y)
    if correlated is not None:
        g = _where(correlated, smith_g2_correlated(wi, wo, alpha_x, alpha_y), g)
    spec = ggx_ndf(h, alpha_x, alpha_y) * fres * g
    diffuse = rho_d / math.pi
    if coat is not None:
        diffuse = diffuse * coat_diffuse(cos_i, cos_o, *coat)
    f = diffuse + rho_s * spec / (4.0 * cos_i * cos_o)
    return _zero_unless((cos_i > 0) & (cos_o > 0), f)
