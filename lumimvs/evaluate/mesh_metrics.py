"""Accuracy / completeness / Chamfer / F-score of a triangle mesh against ground-truth surface samples.

- accuracy(tau): share of the mesh's *area* within ``tau`` of the ground truth, measured on
  area-weighted random samples of the mesh (``spacing`` apart, well below tau), so that a few large
  triangles weigh what they cover, not what their vertices count;
- completeness(tau): share of the visible ground-truth samples within ``tau`` of the mesh (the
  distance to the nearest mesh sample, as for points);
- chamfer: the mean of the two one-way mean distances (mm); F-score as for points.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.evaluate.geometry import check_taus, metrics_from_distances, sample_mesh_surface


def mesh_samples(vertices, faces, spacing: float, seed: int = 0) -> np.ndarray:
    """Area-weighted random samples ``(M, 3)`` of a mesh, about one per ``spacing**2``."""
    return sample_mesh_surface(vertices, faces, spacing, seed)[0]


def evaluate_mesh(vertices, faces, gt_points, taus: float | Sequence[float] = 0.5, gt_surface=None,
                  spacing: float | None = None) -> dict:
    """Metrics of a mesh against ``gt_points (K, 3)`` (completeness) and ``gt_surface`` (dense
    samples of the whole surface, accuracy; default ``gt_points``). ``spacing``: of the mesh samples,
    default a tenth of the smallest tau. Returns the keys of ``evaluate_points`` plus
    ``n_samples`` and ``area`` (mm^2)."""
    scalar, tl = check_taus(taus)
    spacing = float(spacing or min(tl) / 10)
    S = mesh_samples(vertices, faces, spacing)
    G = np.asarray(gt_points, np.float64).reshape(-1, 3)
    if len(G) == 0:
        raise LumimvsError("evaluate: no ground-truth samples")
    surface = G if gt_surface is None else np.asarray(gt_surface, np.float64).reshape(-1, 3)
    d_rec, _ = cKDTree(surface).query(S, workers=-1)
    d_gt, _ = cKDTree(S).query(G, workers=-1)
    return _with_area(metrics_from_distances(d_rec, d_gt, tl[0] if scalar else tl), vertices, faces, len(S))


def _with_area(m: dict, vertices, faces, n: int) -> dict:
    V, F = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    m["area"] = float(0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum())
    m["n_samples"] = n
    m["n_points"] = n
    return m


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of a mesh file (PLY, OBJ, STL, ... through trimesh); ``FormatError`` naming it."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, "no such file")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many kinds for a broken file
        raise FormatError(path, None, f"not a readable mesh ({e})") from None
    if len(mesh.faces) == 0:
        raise FormatError(path, None, "has no faces (a point cloud? use lumimvs evaluate)")
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


def evaluate_mesh_against_capture(mesh_path: str | Path, capture_dir: str | Path,
                                  taus: Sequence[float] = (0.5,), spacing: float | None = None) -> dict:
    """Metrics of a mesh file against a simulated capture's ground truth (``CAPTURE/gt``, as
    ``lumimvs evaluate`` uses it for points: accuracy against the whole surface, completeness of the
    surface that two views see). Exact for taus up to 6 mm."""
    from lumimvs.evaluate.against_gt import ground_truth

    tl = [float(t) for t in taus]
    check_taus(tl)
    V, F = read_mesh(mesh_path)
    S = mesh_samples(V, F, float(spacing or max(min(tl) / 5, 0.1)))  # the ground truth itself is sampled 0.1 mm apart
    g = ground_truth(capture_dir)
    d_rec = g.distances(S)
    d_gt, _ = cKDTree(S).query(g.visible, workers=-1)
    m = _with_area(metrics_from_distances(d_rec, d_gt, tl), V, F, len(S))
    m.update(mesh=str(mesh_path), capture=str(capture_dir))
    return m
