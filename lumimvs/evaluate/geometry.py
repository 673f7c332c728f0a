"""Accuracy / completeness / F-score of a point cloud against ground-truth surface samples.

- accuracy(tau): share of reconstructed points within ``tau`` of the ground-truth surface, the
  distance being that to the nearest ground-truth sample (give samples much denser than tau);
- completeness(tau): share of the *visible* ground-truth samples within ``tau`` of the nearest
  reconstructed point;
- F-score(tau) = 2 P R / (P + R) with P = accuracy, R = completeness (as fractions);
- mean distances both ways (reconstruction -> GT, GT -> reconstruction) and their mean (Chamfer).

Shares are reported in percent. All results are plain Python numbers (JSON-able).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from lumimvs.errors import LumimvsError
from lumimvs.io.files import atomic_path


def as_points(a, what: str) -> np.ndarray:
    """``a`` as a finite, non-empty ``(N, 3)`` float64 array; ``LumimvsError`` naming ``what`` otherwise."""
    a = np.asarray(a, np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise LumimvsError(f"evaluate: {what} must be an (N, 3) array, got shape {a.shape}")
    if len(a) == 0:
        raise LumimvsError(f"evaluate: {what} is empty (no points)")
    if not np.all(np.isfinite(a)):
        raise LumimvsError(f"evaluate: {what} contains non-finite coordinates")
    return a


def sample_mesh_surface(vertices, faces, spacing: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Dense random samples ``(M, 3)`` and their face normals on a triangle mesh, about one per
    ``spacing**2`` of area (use ``spacing`` well below tau), to evaluate against a mesh."""
    V = np.asarray(vertices, np.float64)
    Fc = np.asarray(faces, np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or Fc.ndim != 2 or Fc.shape[1] != 3 or len(Fc) == 0:
        raise LumimvsError(f"evaluate: a mesh needs (V, 3) vertices and (F, 3) faces, got {V.shape}, {Fc.shape}")
    if Fc.min() < 0 or Fc.max() >= len(V):
        raise LumimvsError("evaluate: mesh face indices out of range")
    a, b, c = V[Fc[:, 0]], V[Fc[:, 1]], V[Fc[:, 2]]
    cr = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cr, axis=1)
    n_f = cr / np.maximum(2 * area[:, None], 1e-300)
    rng = np.random.default_rng(seed)
    m = max(1, int(np.ceil(area.sum() / spacing ** 2)))
    f = rng.choice(len(Fc), m, p=area / area.sum())
    r1, r2 = rng.uniform(size=(2, m))
    s1 = np.sqrt(r1)
    pts = (1 - s1)[:, None] * a[f] + (s1 * (1 - r2))[:, None] * b[f] + (s1 * r2)[:, None] * c[f]
    return pts, n_f[f]


def point_distances(points, gt_points, gt_visible=None, gt_surface=None) -> tuple[np.ndarray, np.ndarray]:
    """``(d_rec (N,), d_gt (M_visible,))``: nearest-neighbour distances both ways.

    ``d_rec`` is measured to ``gt_surface`` if given, else to ``gt_points``; ``d_gt`` from the
    (visible) ``gt_points`` to the reconstruction.
    """
    P = as_points(points, "the reconstruction")
    G = as_points(gt_points, "the ground-truth samples")
    if gt_visible is not None:
        vis = np.asarray(gt_visible, bool).reshape(-1)
        if len(vis) != len(G):
            raise LumimvsError(f"evaluate: gt_visible has {len(vis)} entries for {len(G)} ground-truth samples")
        Gv = G[vis]
        if len(Gv) == 0:
            raise LumimvsError("evaluate: no ground-truth sample is visible")
    else:
        Gv = G
    d_rec, _ = cKDTree(G if gt_surface is None else as_points(gt_surface, "the ground-truth surface")).query(P, k=1, workers=-1)
    d_gt, _ = cKDTree(P).query(Gv, k=1, workers=-1)
    return d_rec, d_gt


def check_taus(taus) -> tuple[bool, list[float]]:
    """``(was a scalar, the positive thresholds as a list)``; ``LumimvsError`` for a threshold <= 0."""
    scalar = np.isscalar(taus)
    tl = [float(taus)] if scalar else [float(t) for t in taus]
    if not tl or any(t <= 0 for t in tl):
        raise LumimvsError(f"evaluate: taus must be positive, got {tl}")
    return scalar, tl


def metrics_from_distances(d_rec: np.ndarray, d_gt: np.ndarray, taus: float | Sequence[float] = 1.0) -> dict:
    """The metrics of ``evaluate_points`` from the distances of ``point_distances``."""
    scalar, tl = check_taus(taus)
    acc = [float(np.mean(d_rec <= t)) for t in tl]
    comp = [float(np.mean(d_gt <= t)) for t in tl]
    f = [0.0 if a + c == 0 else 2 * a * c / (a + c) for a, c in zip(acc, comp)]
    return {
        "tau": tl[0] if scalar else tl,
        "accuracy": acc[0] if scalar else acc,
        "completeness": comp[0] if scalar else comp,
        "fscore": f[0] if scalar else f,
        "n_points": len(d_rec),
        "n_gt": len(d_gt),
        "mean_dist_rec_to_gt": float(d_rec.mean()),
        "mean_dist_gt_to_rec": float(d_gt.mean()),
        "chamfer": float(0.5 * (d_rec.mean() + d_gt.mean())),
        "median_dist_rec_to_gt": float(np.median(d_rec)),
    }


def evaluate_points(points, gt_points, taus: float | Sequence[float] = 1.0, gt_visible=None, gt_surface=None) -> dict:
    """Metrics of ``points (N, 3)`` against ``gt_points (M, 3)`` (same frame, mm).

    Accuracy, completeness and F-score are fractions in [0, 1] (as the benchmarks' JSON).
    ``gt_surface`` (dense samples of the whole surface), if given, is what accuracy is measured
    against, while completeness counts ``gt_points`` (e.g. only the surface the cameras see).

    Returns ``{"tau": [...], "accuracy": [...], "completeness": [...], "fscore": [...], "n_points",
    "n_gt", "mean_dist_rec_to_gt", "mean_dist_gt_to_rec", "chamfer", "median_dist_rec_to_gt"}``;
    with a single (scalar) ``tau`` the per-tau entries are scalars.
    """
    check_taus(taus)  # bad taus fail before any tree is built
    return metrics_from_distances(*point_distances(points, gt_points, gt_visible, gt_surface), taus)


def error_colors(dist: np.ndarray, tau: float) -> np.ndarray:
    """uint8 colours: green (0) -> yellow (tau) -> red (>= 2 tau)."""
    x = np.clip(np.asarray(dist) / (2 * tau), 0, 1)
    r = np.clip(2 * x, 0, 1)
    g = np.clip(2 - 2 * x, 0, 1)
    return (np.stack([r, g, np.zeros_like(x)], -1) * 255).round().astype(np.uint8)


def write_error_ply(path: str | Path, points, gt_points=None, tau: float = 1.0, normals=None,
                    distances: np.ndarray | None = None) -> Path:
    """A PLY of the reconstruction coloured by distance to the ground truth, with an ``error`` field
    (``distances``, the ``d_rec`` of ``point_distances``, or measured to ``gt_points``)."""
    from lumimvs.io.ply import write_points_ply

    P = as_points(points, "the reconstruction")
    if distances is None:
        d, _ = cKDTree(as_points(gt_points, "the ground-truth samples")).query(P, k=1, workers=-1)
    else:
        d = np.asarray(distances, np.float64)
        if d.shape != (len(P),):
            raise LumimvsError(f"evaluate: {len(d)} distances for {len(P)} points")
    return write_points_ply(path, P, normal=normals, color=error_colors(d, tau), extra={"error": d.astype(np.float32)})


def write_histogram(path: str | Path, points, gt_points, taus: float | Sequence[float] = 1.0, gt_visible=None,
                    title: str = "", distances: tuple[np.ndarray, np.ndarray] | None = None) -> Path:
    """PNG with histograms of the distances both ways and the taus marked (``distances``: the
    ``(d_rec, d_gt)`` of ``point_distances``, else measured here)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tl = [float(taus)] if np.isscalar(taus) else [float(t) for t in taus]
    d_rec, d_gt = point_distances(points, gt_points, gt_visible) if distances is None else distances
    hi = max(3 * max(tl), float(np.percentile(np.concatenate([d_rec, d_gt]), 99)))
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, d, name in ((axes[0], d_rec, "reconstruction -> GT (accuracy)"),
                        (axes[1], d_gt, "GT -> reconstruction (completeness)")):
        ax.hist(np.minimum(d, hi), bins=60, range=(0, hi), color="#4477aa")
        for k, t in enumerate(tl):  # labels stepped down so that close taus do not overprint
            ax.axvline(t, color="#cc3311", lw=1)
            ax.text(t, ax.get_ylim()[1] * (0.92 - 0.08 * k), f" {100 * np.mean(d <= t):.1f}% <= {t:g}", color="#cc3311",
                    fontsize=8)
        ax.set_xlabel("distance (mm)")
        ax.set_title(name, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path
