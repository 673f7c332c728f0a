import json

import numpy as np
import pytest

from lumimvs.errors import LumimvsError
from lumimvs.evaluate import evaluate_points, write_error_ply, write_histogram
from lumimvs.io.ply import read_ply


def _plane_samples(step=0.05, half=10.0):
    g = np.arange(-half, half + 1e-9, step)
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], -1)


def test_shifted_cloud_accuracy_on_both_sides_of_tau():
    gt = _plane_samples()
    rng = np.random.default_rng(0)
    rec = gt[rng.choice(len(gt), 500, replace=False)] + np.array([0, 0, 0.7])  # 0.7 mm above the surface
    m = evaluate_points(rec, gt, [0.5, 0.69, 0.71, 1.0])
    assert m["accuracy"] == [0.0, 0.0, 1.0, 1.0]
    assert m["tau"] == [0.5, 0.69, 0.71, 1.0]
    assert m["n_points"] == 500 and m["n_gt"] == len(gt)
    assert abs(m["mean_dist_rec_to_gt"] - 0.7) < 1e-9 and abs(m["median_dist_rec_to_gt"] - 0.7) < 1e-9
    json.dumps(m)  # JSON-able


def test_half_shifted_and_completeness():
    gt = _plane_samples(step=0.5, half=2.0)  # 9 x 9 samples
    rec = gt.copy()
    rec[: len(rec) // 2, 2] += 2.0  # half the points 2 mm off
    m = evaluate_points(rec, gt, [1.0, 2.5])
    n_off = len(rec) // 2
    assert m["accuracy"][0] == pytest.approx((len(rec) - n_off) / len(rec))
    assert m["accuracy"][1] == 1.0
    # completeness: each GT sample whose own copy moved away still has a neighbour within 0.5 mm
    # unless its whole neighbourhood moved; compute it by hand
    kept = rec[n_off:]
    d = np.min(np.linalg.norm(gt[:, None] - kept[None], axis=-1), axis=1)
    assert m["completeness"][0] == pytest.approx(np.mean(d <= 1.0))
    a, c = m["accuracy"][0], m["completeness"][0]
    assert m["fscore"][0] == pytest.approx(2 * a * c / (a + c))


def test_completeness_uses_visible_samples_only():
    gt = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    rec = np.array([[0.0, 0, 0.2]])
    assert evaluate_points(rec, gt, 0.5)["completeness"] == 0.5
    m = evaluate_points(rec, gt, 0.5, gt_visible=[True, False])
    assert m["completeness"] == 1.0 and m["accuracy"] == 1.0 and m["fscore"] == 1.0
    assert m["n_gt"] == 1


def test_outputs(tmp_path):
    gt = _plane_samples(step=0.2, half=3.0)
    rec = gt[::7] + np.array([0, 0, 0.3])
    ply = write_error_ply(tmp_path / "err.ply", rec, gt, tau=1.0)
    arr = read_ply(ply)
    assert np.allclose(arr["error"], 0.3, atol=1e-6) and set(arr.dtype.names) >= {"x", "red", "error"}
    png = write_histogram(tmp_path / "hist.png", rec, gt, [0.25, 1.0])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_inputs():
    gt = _plane_samples(step=1.0, half=1.0)
    with pytest.raises(LumimvsError, match="reconstruction is empty"):
        evaluate_points(np.zeros((0, 3)), gt)
    with pytest.raises(LumimvsError, match=r"\(N, 3\)"):
        evaluate_points(np.zeros((4, 2)), gt)
    with pytest.raises(LumimvsError, match="positive"):
        evaluate_points(gt, gt, [0.0])
    with pytest.raises(LumimvsError, match="no ground-truth sample is visible"):
        evaluate_points(gt, gt, 1.0, gt_visible=np.zeros(len(gt), bool))


def test_mesh_samples_shifted_square():
    from lumimvs.evaluate import sample_mesh_surface

    V = np.array([[0.0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    gt, n = sample_mesh_surface(V, F, spacing=0.05)
    assert len(gt) >= 40000 and np.allclose(gt[:, 2], 0) and np.allclose(np.abs(n[:, 2]), 1)
    g = np.arange(1, 9.01, 0.5)
    x, y = np.meshgrid(g, g)
    rec = np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.4)], -1)
    m = evaluate_points(rec, gt, [0.38, 0.45])
    assert m["accuracy"] == [0.0, 1.0]
    with pytest.raises(LumimvsError, match="out of range"):
        sample_mesh_surface(V, np.array([[0, 1, 7]]), 0.1)


def test_accuracy_against_the_whole_surface():
    # completeness only on the visible half, accuracy against the whole surface
    gt = np.stack([np.linspace(0, 10, 101), np.zeros(101), np.zeros(101)], 1)
    rec = gt[::2] + [0.0, 0.0, 0.3]
    seen = gt[:50]
    m = evaluate_points(rec, seen, [0.5], gt_surface=gt)
    assert m["accuracy"] == [1.0]              # every point is near the surface ...
    assert m["completeness"] == [1.0]          # ... and the visible half is covered
    assert evaluate_points(rec, seen, [0.5])["accuracy"][0] < 0.6   # without the surface: off-half points count as wrong
