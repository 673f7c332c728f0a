"""A small simulated capture and its reconstruction, shared by the export and mesh tests."""

import numpy as np
import pytest
import torch


@pytest.fixture(scope="session")
def small_rec(tmp_path_factory):
    """``(capture, rec)``: the painted egg (textured, so full-on stereo matches it) seen by 12 views
    of 123 x 90 pixels, reconstructed with ``--method fullon`` (~20 s on 2 cores)."""
    from lumimvs.capture.simulate import SimulateConfig
    from lumimvs.capture.simulate import run as simulate
    from lumimvs.features.transform import FeatureConfig
    from lumimvs.pipeline import ReconstructConfig, run

    root = tmp_path_factory.mktemp("export")
    cap, rec = root / "CAP", root / "REC"
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        simulate(SimulateConfig(scene="painted-egg", rig="lightstage-lite", scale=0.03, views=12, patterns=("fullon", "faces"),
                                supersample=1, shadows=False, noise=False), cap, progress=False)
        run(ReconstructConfig(features=FeatureConfig(method="fullon")), cap, rec, progress=False)
    finally:
        torch.set_num_threads(n)
    return cap, rec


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
