"""Shared test helpers (import as ``from helpers import ...``; pytest puts tests/ on sys.path)."""

import numpy as np

from lumimvs.render.points import SurfacePoints
from lumimvs.render.sampling import _orthonormal_tangents


def random_points(rng: np.random.Generator, P: int, channels: int | None = None, radius: float = 60.0,
                  alpha=(0.006, 0.5)) -> SurfacePoints:
    """Random points near the turntable with random frames and GGX materials."""
    n = rng.normal(size=(P, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t1, t2 = _orthonormal_tangents(n)
    phi = rng.uniform(0, np.pi, P)
    tangent = np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2
    rho_d = rng.uniform(0, 1, P) if channels is None else rng.uniform(0, 1, (P, channels))
    la = np.log(alpha)
    return SurfacePoints(rng.uniform(-radius, radius, (P, 3)), n, tangent, rho_d, rng.uniform(0, 10, P),
                         np.exp(rng.uniform(*la, P)), np.exp(rng.uniform(*la, P)))




# a small, fast capture configuration: the lite rig (1,536 LEDs) at 1/32 of the 4096 x 3000 sensor (128 x 94)
SMALL_CAPTURE = dict(rig="lightstage-lite", scale=1 / 32, views=4, supersample=1, shadows=False, noise=False, file_type="tiff")
