import os

import numpy as np
import pytest
from helpers import SMALL_CAPTURE
from scipy.spatial import cKDTree

from lumimvs.capture.simulate import SimulateConfig, run
from lumimvs.evaluate.against_gt import evaluate_reconstruction, ground_truth
from lumimvs.evaluate.geometry import evaluate_points
from lumimvs.io.ply import read_ply, read_points_ply, write_points_ply


@pytest.mark.slow
def test_evaluate_reconstruction_matches_a_plain_evaluation(tmp_path):
    cap = run(SimulateConfig(scene="glossy-blob", patterns=("fullon",), **{**SMALL_CAPTURE, "views": 2}), tmp_path / "cap",
              progress=False)
    g = ground_truth(cap)
    assert ground_truth(cap) is g  # kept in memory
    rng = np.random.default_rng(0)
    pts = g.visible[::5] + rng.normal(scale=0.6, size=(len(g.visible[::5]), 3))
    ply = write_points_ply(tmp_path / "rec.ply", pts)
    pts, _ = read_points_ply(ply)  # as stored (float32)
    m = evaluate_reconstruction(ply, cap, [0.5, 1.0], out_dir=tmp_path)
    plain = evaluate_points(pts, g.visible, [0.5, 1.0], gt_surface=g.surface)
    for k in ("accuracy", "completeness", "fscore", "mean_dist_rec_to_gt", "chamfer"):
        np.testing.assert_allclose(m[k], plain[k], err_msg=k)
    assert 0.2 < m["accuracy"][0] < 0.9  # the noise puts points on both sides of tau
    d, _ = cKDTree(g.surface).query(pts)
    np.testing.assert_allclose(read_ply(tmp_path / "errors.ply")["error"], d, rtol=1e-6)
    # far from the surface the distance comes from the coarse samples: at most their spacing too long
    far = g.visible[:50] + np.array([0.0, 0.0, 25.0])
    exact, _ = cKDTree(g.surface).query(far)
    assert exact.min() > 6.0
    got = g.distances(far)
    assert np.all(got >= exact - 1e-9) and np.all(got <= exact + 1.0) and np.any(got > exact)
    # a re-simulated capture is read again, not served from memory
    st = (cap / "gt" / "samples.ply").stat()
    os.utime(cap / "gt" / "samples.ply", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert ground_truth(cap) is not g
