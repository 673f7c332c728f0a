"""Completeness by region of the ground truth: which part of an object a reconstruction misses.

The ground-truth samples a capture's views see (``gt/samples.ply``) are split into height bands
(quantiles of the object frame's z, the turntable's axis) and by the side their surface faces:
towards the vertical axis through the samples' centroid (``in``: the inside of a bowl, the hole of
a torus) or away from it (``out``). A concave object's shadowed inside and its grazing outer wall
fail differently, and a single completeness figure hides which one a change moved. What it showed
on concave-bowl is in ``docs/results.md``, "Shipping model 4".
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from lumimvs.errors import LumimvsError
from lumimvs.evaluate.geometry import as_points


def facing_inward(samples: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``(K,)`` bool: the outward normal of each sample ``(K, 3)`` points towards the vertical (z) axis
    through the samples' centroid. Samples on the axis count as facing out."""
    c = samples[:, :2] - samples[:, :2].mean(0)
    return (normals[:, :2] * c).sum(1) < 0


def completeness_by_region(points, samples, normals, tau: float = 1.0, bands: int = 4) -> list[dict]:
    """Completeness at ``tau`` (the share of ``samples`` within ``tau`` of a reconstructed point) per side
    (``in`` / ``out``, ``facing_inward``) and per height band (``bands`` equal-count z quantiles).

    Args:
        points: ``(N, 3)`` the reconstruction, object frame.
        samples: ``(K, 3)`` visible ground-truth samples, object frame.
        normals: ``(K, 3)`` their outward normals.
    Returns:
        One dict per region (``side``, ``z_from``, ``z_to``, ``samples``, ``completeness`` in [0, 1]),
        ``in`` first, bands from the bottom up; empty regions are left out.
    """
    P = as_points(points, "the reconstruction")
    G = as_points(samples, "the ground-truth samples")
    nrm = np.asarray(normals, float)
    if nrm.shape != G.shape:
        raise LumimvsError(f"completeness_by_region: {nrm.shape} normals for {len(G)} samples")
    if bands < 1:
        raise LumimvsError(f"completeness_by_region: bands must be >= 1, got {bands}")
    d, _ = cKDTree(P).query(G, k=1, workers=-1)
    hit = d <= tau
    inward = facing_inward(G, nrm)
    z = G[:, 2]
    edges = np.quantile(z, np.linspace(0, 1, bands + 1))
    band = np.clip(np.searchsorted(edges, z, side="right") - 1, 0, bands - 1)
    rows = []
    for side, on_side in (("in", inward), ("out", ~inward)):
        for b in range(bands):
            m = on_side & (band == b)
            if m.any():
                rows.append({"side": side, "z_from": float(edges[b]), "z_to": float(edges[b + 1]),
                             "samples": int(m.sum()), "completeness": float(hit[m].mean())})
    return rows
