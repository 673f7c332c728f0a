"""Evaluate a reconstruction against a simulated capture's ground truth (``CAPTURE/gt``).

Accuracy is measured against the whole ground-truth surface (dense samples of ``gt/mesh.ply``);
completeness against ``gt/samples.ply``, the surface samples that at least two views see, so
parts no camera sees do not count against the reconstruction.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from lumimvs.errors import FormatError
from lumimvs.evaluate.geometry import (
    as_points,
    evaluate_points,
    metrics_from_distances,
    sample_mesh_surface,
    write_error_ply,
    write_histogram,
)
from lumimvs.io.files import OutputExistsError, check_output_dir, write_json_atomic
from lumimvs.io.ply import read_points_ply
from lumimvs.io.provenance import file_sha256, folder_identity


class GroundTruth(NamedTuple):
    surface: np.ndarray
    """``(M, 3)`` dense samples of ``gt/mesh.ply`` (accuracy is measured against these)."""
    visible: np.ndarray
    """``(K, 3)`` the capture's ``gt/samples.ply``, the surface at least two views see (completeness)."""
    surface_tree: cKDTree
    """KD-tree of ``surface``."""
    coarse_tree: cKDTree
    """KD-tree of every 64th sample of ``surface`` (~0.8 mm apart), for points far from it."""
    surface_normals: np.ndarray
    """``(M, 3)`` the outward normals of ``surface`` (their faces'), for signed errors."""

    def distances(self, points: np.ndarray, exact_within: float = 6.0) -> np.ndarray:
        """Distance of each point ``(N, 3)`` to the surface: exact (to the dense samples) up to
        ``exact_within`` mm, beyond it to the coarse samples, which over-estimates by at most their
        spacing. A nearest-neighbour search far from millions of samples visits most of them: the
        5 K points of a full-on reconstruction took 5.9 s exactly, 1.2 s this way."""
        d, _ = self.surface_tree.query(points, distance_upper_bound=exact_within, workers=-1)
        far = ~np.isfinite(d)
        if far.any():
            d[far], _ = self.coarse_tree.query(points[far], workers=-1)
        return d


@functools.lru_cache(maxsize=2)
def _ground_truth(gt: Path, stamp: tuple, spacing: float) -> GroundTruth:
    mesh = trimesh.load(gt / "mesh.ply", force="mesh")
    surface, normals = sample_mesh_surface(mesh.vertices, mesh.faces, spacing)
    visible = np.asarray(trimesh.load(gt / "samples.ply").vertices)
    if len(visible) == 0:
        raise FormatError(gt / "samples.ply", None, "contains no points")
    return GroundTruth(surface, visible, cKDTree(surface), cKDTree(surface[::64]), normals)


def ground_truth(capture_dir: str | Path, spacing: float = 0.1) -> GroundTruth:
    """The ground truth of a simulated capture. The dense surface (millions of samples at 0.1 mm)
    and its KD-tree take seconds to build, so the last two captures' are kept in memory (keyed by
    the files' sizes and times: a re-simulated capture is read again)."""
    gt = (Path(capture_dir) / "gt").resolve()
    stamp = []
    for f in ("mesh.ply", "samples.ply"):
        if not (gt / f).is_file():
            raise FormatError(gt / f, None, "no such file (only simulated captures have ground truth)")
        st = (gt / f).stat()
        stamp.append((st.st_size, st.st_mtime_ns))
    return _ground_truth(gt, tuple(stamp), float(spacing))


def load_ground_truth(capture_dir: str | Path, spacing: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """``(surface (M, 3), visible (K, 3))``: dense mesh samples and the capture's visible samples."""
    g = ground_truth(capture_dir, spacing)
    return g.surface, g.visible


OUTPUTS = ("metrics.json", "errors.ply", "errors.png")


def check_outputs(out_dir: str | Path, overwrite: bool, names: Sequence[str] = OUTPUTS) -> Path:
    """Refuse, before any work, an ``out_dir`` that cannot be a folder or that holds one of the
    evaluation's outputs (``names``) unless ``overwrite``."""
    out = check_output_dir(out_dir)
    there = [n for n in names if (out / n).exists()]
    if there and not overwrite:
        raise OutputExistsError(f"{out}: holds {', '.join(there)} of an earlier evaluation; pass --overwrite to "
                                "replace them or choose another --out")
    return out


def evaluate_reconstruction(points_ply: str | Path, capture_dir: str | Path, taus: Sequence[float] = (1.0,),
                            out_dir: str | Path | None = None, overwrite: bool = False) -> dict:
    """Metrics (fractions) of a point cloud at each ``tau`` (mm); with ``out_dir``, also
    ``metrics.json`` (with ``made_from``: the point cloud's checksum and the ground truth's
    identity), ``errors.ply`` (points coloured by error at the first tau) and ``errors.png``; an
    earlier evaluation's files there are refused unless ``overwrite``.
    Accuracy and completeness are exact for taus up to 6 mm (``GroundTruth.distances``)."""
    if out_dir is not None:
        check_outputs(out_dir, overwrite)
    xyz = as_points(read_points_ply(points_ply)[0], f"{points_ply}")
    g = ground_truth(capture_dir)
    d_rec = g.distances(xyz)
    d_gt, _ = cKDTree(xyz).query(g.visible, workers=-1)
    m = metrics_from_distances(d_rec, d_gt, [float(t) for t in taus])
    m.update(points=str(points_ply), capture=str(capture_dir))
    if out_dir is not None:
        out = Path(out_dir)
        m["made_from"] = {"points": {"path": str(points_ply), "points_sha256": file_sha256(points_ply)},
                          "ground_truth": folder_identity(Path(capture_dir) / "gt")}
        write_json_atomic(out / "metrics.json", m)
        write_error_ply(out / "errors.ply", xyz, tau=m["tau"][0], distances=d_rec)
        write_histogram(out / "errors.png", xyz, g.visible, m["tau"], title=Path(points_ply).name, distances=(d_rec, d_gt))
    return m


__all__ = ["GroundTruth", "evaluate_points", "evaluate_reconstruction", "ground_truth", "load_ground_truth"]
