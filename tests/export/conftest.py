"""Helpers of the export and mesh tests (their capture, ``small_rec``, is in ``tests/conftest.py``)."""

import numpy as np
import pytest


def gt_surface(capture, spacing=0.05):
    """Dense samples of the capture's ground-truth mesh and their KD-tree."""
    import trimesh
    from scipy.spatial import cKDTree

    from lumimvs.evaluate.geometry import sample_mesh_surface

    mesh = trimesh.load(capture / "gt" / "mesh.ply", force="mesh")
    pts, _ = sample_mesh_surface(mesh.vertices, mesh.faces, spacing)
    return cKDTree(pts)


@pytest.fixture
def rng():
    return np.random.default_rng(0)
