"""Evaluate a reconstruction against a simulated capture's ground truth (``CAPTURE/gt``).

Accuracy is measured against the whole ground-truth surface (dense samples of ``gt/mesh.ply``);
completeness against ``gt/samples.ply``, the surface samples that at least two views see, so
parts no camera sees do not count against the reconstruction.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from lumimvs.errors import FormatError
from lumimvs.evaluate.geometry import evaluate_points, sample_mesh_surface, write_error_ply, write_histogram
from lumimvs.io.files import write_json_atomic
from lumimvs.io.ply import read_points_ply


def load_ground_truth(capture_dir: str | Path, spacing: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """``(surface (M, 3), visible (K, 3))``: dense mesh samples and the capture's visible samples."""
    gt = Path(capture_dir) / "gt"
    for f in ("mesh.ply", "samples.ply"):
        if not (gt / f).is_file():
            raise FormatError(gt / f, None, "no such file (only simulated captures have ground truth)")
    mesh = trimesh.load(gt / "mesh.ply", force="mesh")
    surface, _ = sample_mesh_surface(mesh.vertices, mesh.faces, spacing)
    visible = np.asarray(trimesh.load(gt / "samples.ply").vertices)
    if len(visible) == 0:
        raise FormatError(gt / "samples.ply", None, "contains no points")
    return surface, visible


def evaluate_reconstruction(points_ply: str | Path, capture_dir: str | Path, taus: Sequence[float] = (1.0,),
                            out_dir: str | Path | None = None) -> dict:
    """Metrics (fractions) of a point cloud at each ``tau`` (mm); with ``out_dir``, also
    ``metrics.json``, ``errors.ply`` (points coloured by error at the first tau) and ``errors.png``."""
    xyz, _ = read_points_ply(points_ply)
    surface, visible = load_ground_truth(capture_dir)
    m = evaluate_points(xyz, visible, [float(t) for t in taus], gt_surface=surface)
    m.update(points=str(points_ply), capture=str(capture_dir))
    if out_dir is not None:
        out = Path(out_dir)
        write_json_atomic(out / "metrics.json", m)
        write_error_ply(out / "errors.ply", xyz, surface, tau=m["tau"][0])
        write_histogram(out / "errors.png", xyz, visible, m["tau"], title=Path(points_ply).name)
    return m


__all__ = ["evaluate_points", "evaluate_reconstruction", "load_ground_truth"]
