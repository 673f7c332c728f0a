import numpy as np
import pytest
import trimesh
from helpers import SMALL_CAPTURE
from scipy.spatial import cKDTree

from lumimvs.baselines.oracle import object_points, oracle_image
from lumimvs.capture.format import load_capture
from lumimvs.capture.scenes import load_scene
from lumimvs.capture.simulate import SimulateConfig, run
from lumimvs.errors import FormatError
from lumimvs.pipeline import cams_from_object


def test_oracle_points_are_the_surface_and_the_same_in_every_view(tmp_path):
    cap = load_capture(run(SimulateConfig(scene="glossy-blob", patterns=("fullon",), **SMALL_CAPTURE), tmp_path / "c",
                           progress=False))
    scene = load_scene("glossy-blob", cap.rig.working_volume)
    P0, m0 = object_points(cap, 0)
    # on the mesh: near a dense sampling of it
    dense, _ = trimesh.sample.sample_surface(scene.mesh, 400_000, seed=0)
    d, _ = cKDTree(dense).query(P0[m0])
    assert np.median(d) < 0.15 and np.quantile(d, 0.99) < 0.5
    # view 1 sees the same object point at the pixel it projects to (where not occluded)
    K, T1 = cap.rig.camera.K, cams_from_object(cap)[1]
    Y = P0[m0] @ T1[:3, :3].T + T1[:3, 3]
    u, v = (K[0, 0] * Y[:, 0] / Y[:, 2] + K[0, 2]).round().astype(int), (K[1, 1] * Y[:, 1] / Y[:, 2] + K[1, 2]).round().astype(int)
    P1, m1 = object_points(cap, 1)
    inside = (u >= 0) & (u < m1.shape[1]) & (v >= 0) & (v < m1.shape[0])
    u, v, X0 = u[inside], v[inside], P0[m0][inside]
    seen = m1[v, u]
    gap = np.linalg.norm(P1[v[seen], u[seen]] - X0[seen], axis=1)
    footprint = np.linalg.norm(cap.rig.camera.center) / K[0, 0]
    assert seen.sum() > 0.3 * len(X0)
    assert np.median(gap) < footprint  # the nearest pixel's point: within a pixel's footprint
    img = oracle_image(cap, 0)
    assert img.shape == m0.shape + (4,) and np.all(img[~m0] == 0) and 0.3 < np.abs(img[m0]).mean() < 0.9


def test_oracle_needs_ground_truth(tmp_path):
    cap = load_capture(run(SimulateConfig(scene="glossy-blob", patterns=("fullon",), **{**SMALL_CAPTURE, "views": 2}),
                           tmp_path / "c", progress=False))
    (cap.root / "gt" / "views" / "01" / "depth.npy").unlink()
    with pytest.raises(FormatError, match="01/depth.npy.*ground truth"):
        oracle_image(cap, 1)
