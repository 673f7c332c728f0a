"""Per-point Fresnel of the specular term, and a small table of real metals.

The paper's generator gives every point Schlick's approximation at ``F0 = 0.04`` (a dielectric).
``Fresnel`` gives each point its own: Schlick's with any ``F0``, or the exact unpolarised
reflectance of a complex index of refraction ``eta + i k`` (a dielectric when ``k = 0``, a conductor
otherwise); a coated point (a plastic) also sends its diffuse light through a dielectric coat of
index ``eta``. The formulas are ``lumimvs.render.ggx``'s; ``lumimvs.render.kernels`` fuses them, and the
GGX entry of ``lumimvs.render.brdf`` passes them on. The
sampler's conductor and exact-dielectric options draw them (``docs/results.md``, "Conductors and
Fresnel in the generator").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lumimvs.render.ggx import F0_DIELECTRIC

#: Complex indices of refraction of metals per sRGB channel, ``name: ((eta_R, eta_G, eta_B), (k_R,
#: k_G, k_B))``, as Mitsuba 3's ``conductor`` plugin reduces its spectral data in ``scalar_rgb``
#: (the renderer of the independent photos; ``tests/render/test_fresnel.py`` checks the table
#: against it where it is installed). Ni, Mo and V are its ``*_palik`` entries.
METALS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "Al": ((1.6575, 0.880405, 0.521244), (9.22381, 6.2695, 4.837)),
    "Ag": ((0.155276, 0.116728, 0.138388), (4.82835, 3.12222, 2.1469)),
    "Au": ((0.143036, 0.375307, 1.44205), (3.983, 2.38556, 1.60336)),
    "Cu": ((0.201005, 0.92375, 1.10222), (3.91326, 2.45305, 2.14209)),
    "Cr": ((4.36967, 2.91651, 1.6549), (5.20655, 4.23131, 3.7547)),
    "Ni_palik": ((2.3673, 1.66337, 1.46708), (4.49881, 3.05015, 2.34544)),
    "W": ((4.37082, 3.30025, 2.99841), (3.50064, 2.60487, 2.27323)),
    "Mo_palik": ((4.48397, 3.52513, 2.77631), (4.11144, 3.42083, 3.15061)),
    "V_palik": ((4.27758, 3.51295, 2.76107), (3.4913, 2.88945, 3.11152)),
    "Be": ((4.18501, 3.18503, 2.78406), (3.83547, 3.01012, 2.86899)),
}


def normal_reflectance(eta, k=0.0):
    """Reflectance at normal incidence of complex IOR ``eta + i k``: ``((eta - 1)^2 + k^2) /
    ((eta + 1)^2 + k^2)``, the ``F0`` that makes Schlick's approximation of it."""
    eta, k = np.asarray(eta, np.float64), np.asarray(k, np.float64)
    return ((eta - 1) ** 2 + k**2) / ((eta + 1) ** 2 + k**2)


def metal_channels() -> np.ndarray:
    """``(3 * len(METALS), 2)``: every (metal, channel) of ``METALS`` as one grey ``(eta, k)``."""
    return np.array([(e, k) for eta, kap in METALS.values() for e, k in zip(eta, kap)])


@dataclass
class Fresnel:
    """Fresnel of ``P`` points: Schlick's with ``f0`` where ``eta == 0``, else the exact
    reflectance of ``eta + i k`` (``lumimvs.render.ggx.fresnel_reflectance``).

    Attributes:
        f0: ``(P,)`` Schlick's reflectance at normal incidence (read where ``eta == 0``).
        eta: ``(P,)`` real part of the complex IOR, 0 for Schlick's approximation.
        k: ``(P,)`` imaginary part (extinction; 0 for a dielectric).
        coat: ``(P,)`` bool, a dielectric coat of index ``eta`` (``k = 0``) over the diffuse base
            (``lumimvs.render.coat``); ``None``: no point has one.
        correlated: ``(P,)`` bool, height-correlated Smith masking instead of the separable one
            (``lumimvs.render.ggx.smith_g2_correlated``; not a Fresnel, but the same per-point
            options of the GGX lobe); ``None``: separable everywhere.
    """

    f0: np.ndarray
    eta: np.ndarray
    k: np.ndarray
    coat: np.ndarray = field(default=None)
    correlated: np.ndarray = field(default=None)

    def __post_init__(self):
        self.coat = np.zeros(len(self.f0), bool) if self.coat is None else np.asarray(self.coat, bool)
        self.correlated = np.zeros(len(self.f0), bool) if self.correlated is None else np.asarray(self.correlated, bool)
        bad = self.coat & ((self.eta <= 0) | (self.k != 0))
        if bad.any():
            raise ValueError(f"{int(bad.sum())} coated points without a dielectric index (eta > 0, k = 0)")

    @classmethod
    def schlick(cls, f0) -> Fresnel:
        f0 = np.asarray(f0, np.float64)
        return cls(f0, np.zeros_like(f0), np.zeros_like(f0))

    @classmethod
    def exact(cls, eta, k=None) -> Fresnel:
        eta = np.asarray(eta, np.float64)
        if np.any(eta <= 0):
            raise ValueError("the real part eta of an exact Fresnel must be > 0")
        k = np.zeros_like(eta) if k is None else np.broadcast_to(np.asarray(k, np.float64), eta.shape).copy()
        return cls(np.full_like(eta, F0_DIELECTRIC), eta, k)

    @classmethod
    def default(cls, n: int) -> Fresnel:
        """The paper's: Schlick at ``F0 = 0.04`` for ``n`` points."""
        return cls.schlick(np.full(n, F0_DIELECTRIC))

    def __len__(self) -> int:
        return len(self.f0)

    def take(self, idx) -> Fresnel:
        return Fresnel(self.f0[idx], self.eta[idx], self.k[idx], self.coat[idx], self.correlated[idx])

    @staticmethod
    def concat(parts: list[Fresnel]) -> Fresnel:
        return Fresnel(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("f0", "eta", "k", "coat", "correlated")))
