"""Screened Poisson surface reconstruction of ``points.ply`` (pymeshlab, the ``mesh`` extra).

pymeshlab over open3d: both install as CPU wheels on Python 3.11 without torch, but pymeshlab needs
only numpy (one 106 MB wheel) while open3d pulls in a web-dashboard stack (dash, werkzeug,
nbformat, ipywidgets, pandas, scikit-learn, ...); the Poisson solver is Kazhdan's in both.
"""

from __future__ import annotations

import numpy as np

from lumimvs.errors import LumimvsError


def poisson_mesh(xyz, normals, depth: int = 9, trim: float = 0.05, point_weight: float = 4.0,
                 samples_per_node: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """A watertight screened-Poisson surface of oriented points ``(N, 3)`` (object frame, mm),
    with the vertices whose octree density is below the ``trim`` quantile removed (with their
    faces): Poisson closes holes with surface far from any point, where the density is lowest.
    Returns ``(vertices (V, 3), faces (F, 3))``."""
    try:
        import pymeshlab
    except ImportError:
        raise LumimvsError("lumimvs mesh needs pymeshlab: pip install 'lumimvs[mesh]' (or pip install pymeshlab)") from None
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    if len(xyz) < 10:
        raise LumimvsError(f"a surface needs oriented points: got {len(xyz)}")
    if not 0 <= trim < 1:
        raise LumimvsError(f"--trim must be a quantile in [0, 1), got {trim}")
    if not 1 <= depth <= 14:
        raise LumimvsError(f"--depth must be in 1..14, got {depth}")
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=xyz, v_normals_matrix=n))
    ms.generate_surface_reconstruction_screened_poisson(depth=int(depth), pointweight=float(point_weight),
                                                        samplespernode=float(samples_per_node), preclean=True)
    m = ms.current_mesh()
    V, F = m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)
    if trim > 0 and m.has_vertex_scalar():
        density = m.vertex_scalar_array()
        keep = density >= np.quantile(density, trim)
        F = F[keep[F].all(1)]
        used = np.unique(F)
        remap = np.full(len(V), -1, np.int64)
        remap[used] = np.arange(len(used))
        V, F = V[used], remap[F]
    if len(F) == 0:
        raise LumimvsError("the Poisson surface is empty after trimming (lower --trim)")
    return V, F


def write_mesh_ply(path, vertices, faces):
    """Binary little-endian PLY with float vertices and int faces, written atomically."""
    from pathlib import Path

    from lumimvs.io.files import atomic_path

    V = np.asarray(vertices, "<f4")
    F = np.asarray(faces, "<i4")
    header = ("ply\nformat binary_little_endian 1.0\ncomment written by lumimvs (object frame, mm)\n"
              f"element vertex {len(V)}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
    faces_rec = np.zeros(len(F), np.dtype([("n", "u1"), ("i", "<i4", (3,))]))
    faces_rec["n"], faces_rec["i"] = 3, F
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(V.tobytes())
        f.write(faces_rec.tobytes())
    return path
