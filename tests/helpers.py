"""Shared test helpers (import as ``from helpers import ...``; pytest puts tests/ on sys.path)."""

import numpy as np

from lumimvs.render.points import SurfacePoints


def orthonormal_tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to unit normals ``n (P, 3)`` and to each other (cross products with
    the coordinate axis least aligned with each normal; not the library's construction)."""
    axis = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    t1 = np.cross(n, axis)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(n, t1)


def random_points(rng: np.random.Generator, P: int, channels: int | None = None, radius: float = 60.0,
                  alpha=(0.006, 0.5)) -> SurfacePoints:
    """Random points near the turntable with random frames and GGX materials."""
    n = rng.normal(size=(P, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t1, t2 = orthonormal_tangents(n)
    phi = rng.uniform(0, np.pi, P)
    tangent = np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2
    rho_d = rng.uniform(0, 1, P) if channels is None else rng.uniform(0, 1, (P, channels))
    la = np.log(alpha)
    return SurfacePoints(rng.uniform(-radius, radius, (P, 3)), n, tangent, rho_d, rng.uniform(0, 10, P),
                         np.exp(rng.uniform(*la, P)), np.exp(rng.uniform(*la, P)))




# a small, fast capture configuration: the lite rig (1,536 LEDs) at 1/32 of the 4096 x 3000 sensor (128 x 94)
SMALL_CAPTURE = dict(rig="lightstage-lite", scale=1 / 32, views=4, supersample=1, shadows=False, noise=False, file_type="tiff")


def gt_surface(capture, spacing=0.05):
    """Dense samples of the capture's ground-truth mesh and their KD-tree."""
    import trimesh
    from scipy.spatial import cKDTree

    from lumimvs.evaluate.geometry import sample_mesh_surface

    mesh = trimesh.load(capture / "gt" / "mesh.ply", force="mesh")
    pts, _ = sample_mesh_surface(mesh.vertices, mesh.faces, spacing)
    return cKDTree(pts)
