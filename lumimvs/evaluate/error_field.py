"""Where a reconstruction's points sit against the true surface: the signed error as a field.

Accuracy at one tau says how many points are off, not how. The signed error (along the true
surface's outward normal, + outside) of every point, split into its smooth part (the median over
the points within ``radius``) and the rest, tells a shared bias from noise: noise is the rest, and
more views or another PatchMatch seed average it away; a smooth part that two reconstructions of
the same feature maps share is set by the features themselves, and every multi-view check passes
it. Split by the elevation of the surface normal (the turntable turns about z, so a band of
elevation is seen under the same rig geometry in every view) it shows which part of the rig's
geometry biases the features. What it showed on the independent-renderer egg is in
``docs/results.md``, "The error of the features is a smooth bias".
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from lumimvs.errors import LumimvsError
from lumimvs.evaluate.geometry import as_points


def signed_errors(points, surface, normals, within: float = 6.0,
                  tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed distance of each point to dense samples of the true surface.

    Args:
        points: ``(N, 3)`` the reconstruction, object frame.
        surface: ``(M, 3)`` dense samples of the true surface (well below the errors of interest apart).
        normals: ``(M, 3)`` their outward unit normals.
        within: points farther than this (mm) from every sample are left out (outliers, not a field).
        tree: the KD-tree of ``surface`` where the caller has one (``GroundTruth.surface_tree``).
    Returns:
        ``(keep (N,) bool, signed (K,) mm, normal (K, 3))`` for the ``K`` kept points: the offset along
        the nearest sample's normal (+ outside) and that normal.
    """
    P = as_points(points, "the reconstruction")
    S = as_points(surface, "the surface samples")
    nrm = np.asarray(normals, np.float64)
    if nrm.shape != S.shape:
        raise LumimvsError(f"signed_errors: {nrm.shape} normals for {len(S)} surface samples")
    d, i = (cKDTree(S) if tree is None else tree).query(P, distance_upper_bound=within, workers=-1)
    keep = np.isfinite(d)
    i = i[keep]
    return keep, np.einsum("ij,ij->i", P[keep] - S[i], nrm[i]), nrm[i]


def smooth_part(points, signed, radius: float) -> np.ndarray:
    """``(K,)`` the median of ``signed`` over the points within ``radius`` (mm) of each point ``(K, 3)``,
    itself included: the error field's part that varies over more than ``radius``."""
    P = as_points(points, "the points")
    s = np.asarray(signed, np.float64)
    if len(s) != len(P) or radius <= 0:
        raise LumimvsError(f"smooth_part: {len(s)} errors for {len(P)} points, radius {radius}")
    near = cKDTree(P).query_ball_point(P, radius, workers=-1)
    return np.array([np.median(s[j]) for j in near])


def field_at(points, signed, at, radius: float, min_points: int = 3) -> np.ndarray:
    """``(L,)`` the median of ``signed`` over the points within ``radius`` of each location ``at (L, 3)``,
    NaN where fewer than ``min_points`` are: two reconstructions' fields compared at the same places."""
    P, A = as_points(points, "the points"), as_points(at, "the locations")
    s = np.asarray(signed, np.float64)
    near = cKDTree(P).query_ball_point(A, radius, workers=-1)
    return np.array([np.median(s[j]) if len(j) >= min_points else np.nan for j in near])


def by_elevation(signed, normals, tau: float = 1.0, step: float = 20.0) -> list[dict]:
    """The signed errors per band of the normal's elevation (degrees above the xy plane, bands ``step``
    wide from -90): ``elevation_from``, ``elevation_to``, ``points``, ``median`` (mm) and ``off`` (the
    share beyond ``tau``). Empty bands are left out."""
    s = np.asarray(signed, np.float64)
    n = np.asarray(normals, np.float64)
    if n.shape != (len(s), 3) or step <= 0:
        raise LumimvsError(f"by_elevation: {n.shape} normals for {len(s)} errors, step {step}")
    el = np.degrees(np.arcsin(np.clip(n[:, 2] / np.linalg.norm(n, axis=1), -1.0, 1.0)))
    edges = np.arange(-90.0, 90.0 + step, step)
    band = np.clip(np.searchsorted(edges, el, side="right") - 1, 0, len(edges) - 2)
    rows = []
    for b in range(len(edges) - 1):
        m = band == b
        if m.any():
            rows.append({"elevation_from": float(edges[b]), "elevation_to": float(min(edges[b + 1], 90.0)),
                         "points": int(m.sum()), "median": float(np.median(s[m])),
                         "off": float((np.abs(s[m]) > tau).mean())})
    return rows
