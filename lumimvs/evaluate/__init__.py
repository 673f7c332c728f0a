"""Evaluation of reconstructions against ground truth (accuracy, completeness, F-score)."""

from lumimvs.evaluate.geometry import (
    evaluate_points,
    sample_mesh_surface,
    write_error_ply,
    write_histogram,
)

__all__ = ["evaluate_points", "sample_mesh_surface", "write_error_ply", "write_histogram"]
