"""Anisotropic GGX microfacet BRDF plus Lambert, written once for numpy and torch arrays.

Directions are unit vectors ``(..., 3)`` in the local shading frame (tangent, bitangent, normal):
``z`` is the normal and ``x`` the direction of roughness ``alpha_x``. The model (DESIGN.md):

    f(w_i, w_o) = rho_d / pi + rho_s * D(h) * F(w_i . h) * G(w_i, w_o) / (4 cos_i cos_o)

with the anisotropic GGX distribution D, Schlick's Fresnel with F0 = 0.04 and the separable
Smith masking-shadowing G = G1(w_i) G1(w_o); zero where ``cos_i <= 0`` or ``cos_o <= 0``.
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


def schlick_fresnel(cos_d, f0: float = F0_DIELECTRIC):
    """Schlick's approximation ``F = F0 + (1 - F0) (1 - cos_d)^5``, ``cos_d = w_i . h``."""
    return f0 + (1.0 - f0) * (1.0 - cos_d) ** 5


def ggx_brdf(wi, wo, rho_d, rho_s, alpha_x, alpha_y):
    """The BRDF ``f(w_i, w_o)`` (1/sr) for local unit directions ``wi, wo (..., 3)``.

    Material parameters broadcast against ``wi[..., 0]``.
    """
    cos_i, cos_o = wi[..., 2], wo[..., 2]
    h = wi + wo
    h = h / _sqrt(_sum_last(h * h))
    cos_d = (wi * h).sum(-1)
    spec = ggx_ndf(h, alpha_x, alpha_y) * schlick_fresnel(cos_d) * smith_g1(wi, alpha_x, alpha_y) * smith_g1(wo, alpha_x, alpha_y)
    f = rho_d / math.pi + rho_s * spec / (4.0 * cos_i * cos_o)
    return _zero_unless((cos_i > 0) & (cos_o > 0), f)
