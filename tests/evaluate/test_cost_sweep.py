"""The depth sweep at ground-truth planes: a textured sphere pins its depth, noise does not, and a
wrong ground truth shows as the offset it is wrong by."""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.evaluate.cost_sweep import CostSweepConfig, run, signed_field, summarize, sweep_view, swept_pixels
from lumimvs.mvs.config import PatchMatchConfig

sys.path.insert(0, str(Path(__file__).parents[1] / "mvs"))
from mvs_scenes import turntable_sphere_scene  # noqa: E402


@pytest.fixture(scope="module")
def sphere():
    """A 4-channel textured sphere (r = 50 mm) in 12 turntable views at 128 x 94, and its footprint (mm / px)."""
    s = turntable_sphere_scene(12, period=(6, 14))  # a few pixels: sharp enough to pin the depth
    depth = s["views"][0][1]
    return {**s, "footprint": float(np.median(depth[depth > 0])) / s["K"][0, 0]}


def _sweep(s, images, depth_shift=0.0, stride=3):
    foot = s["footprint"]
    cfg = CostSweepConfig(max_offset=6 * foot, offset_step=0.5 * foot, tau=foot, stride=stride)
    masks = [torch.from_numpy(v[3]) for v in s["views"]]
    # a small window: at 2.2 mm a pixel, the default 11 px window would span a quarter of the sphere,
    # whose curvature then moves the best plane behind the tangent one
    pm = PatchMatchConfig(mean_sigma=0.5, num_source_views=4, window_radius=2)
    costs = []
    for r in (0, 5):
        _, depth, normal, hit = s["views"][r]
        d = np.where(hit, depth + depth_shift * foot, 0.0)
        costs.append(sweep_view(images, masks, s["K"], s["cams"], r, d, normal.transpose(1, 2, 0), pm, cfg))
    return np.concatenate(costs, axis=1), cfg


def test_a_textured_surface_puts_the_cost_minimum_at_the_true_depth(sphere):
    costs, cfg = _sweep(sphere, [v[0] for v in sphere["views"]])
    out = summarize(costs, cfg)
    assert out["pixels"] > 300
    assert out["hit_rate"] > 0.7 > 3 * out["chance"]  # the misses are oblique pixels near the silhouette
    assert out["median_abs_offset"] == 0.0
    assert out["cost_at_truth"] < 0.2 * out["cost_elsewhere"]


def test_features_that_differ_in_every_view_score_chance(sphere):
    g = torch.Generator().manual_seed(3)
    noise = [torch.rand(v[0].shape, generator=g) for v in sphere["views"]]
    costs, cfg = _sweep(sphere, noise)
    out = summarize(costs, cfg)
    assert abs(out["hit_rate"] - out["chance"]) < 0.08, out
    assert out["cost_at_truth"] == pytest.approx(out["cost_elsewhere"], rel=0.1)  # flat along the ray


def test_a_ground_truth_that_is_too_deep_shows_as_that_offset(sphere):
    costs, cfg = _sweep(sphere, [v[0] for v in sphere["views"]], depth_shift=3.0)
    best = cfg.offsets()[costs.argmin(0)]
    assert np.median(best) == pytest.approx(-3 * sphere["footprint"])
    assert summarize(costs, cfg)["hit_rate"] < 0.1


def test_the_signed_field_puts_a_too_deep_ground_truth_outside_by_its_offset(sphere):
    """With the ground truth 3 px too deep, the cost puts the surface 3 px nearer the camera: the field
    is that offset along the camera axis, projected on the true normal (+ outside), at the true points."""
    s, foot = sphere, sphere["footprint"]
    cfg = CostSweepConfig(max_offset=6 * foot, offset_step=0.5 * foot, tau=foot, stride=3)
    masks = [torch.from_numpy(v[3]) for v in s["views"]]
    pm = PatchMatchConfig(mean_sigma=0.5, num_source_views=4, window_radius=2)
    _, depth, normal, hit = s["views"][0]
    d = np.where(hit, depth + 3 * foot, 0.0)
    n_cam = normal.transpose(1, 2, 0)
    costs = sweep_view([v[0] for v in s["views"]], masks, s["K"], s["cams"], 0, d, n_cam, pm, cfg)
    y, x = swept_pixels(d, masks[0].numpy(), cfg.stride)
    assert costs.shape[1] == len(y)
    points, signed = signed_field(costs, y, x, d, n_cam, s["K"], s["cams"][0], cfg)
    K, T = np.asarray(s["K"]), np.asarray(s["cams"][0])
    ray = np.stack([(x - K[0, 2]) / K[0, 0], (y - K[1, 2]) / K[1, 1], np.ones(len(x))], 1)
    n = n_cam[y, x] / np.linalg.norm(n_cam[y, x], axis=1, keepdims=True)
    expected = -3 * foot * np.sum(ray * n, 1)  # the truth is 3 px nearer: outside, by the ray's share on n
    assert np.median(signed - expected) == pytest.approx(0.0, abs=1e-9)
    assert np.median(signed) > 1.5 * foot  # 3 px along the axis, ~60 % of it along the normal
    # the points are where the (shifted) ground truth puts them, on the sphere 3 px further out
    radius = np.linalg.norm((d[y, x, None] * ray - T[:3, 3]) @ T[:3, :3], axis=1)
    np.testing.assert_allclose(np.linalg.norm(points, axis=1), radius)
    assert np.median(radius) > 50.0 + foot


def test_summarize_by_hand():
    cfg = CostSweepConfig(max_offset=2.0, offset_step=0.5, tau=0.5)
    off = cfg.offsets()
    assert list(off) == [-2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0]
    # four pixels whose costs are lowest at offsets 0, 0.5, -1 and 2: |offset - best| + 1
    costs = np.abs(off[:, None] - np.array([0.0, 0.5, -1.0, 2.0])[None]) + 1
    out = summarize(costs, cfg)
    assert out == {"hit_rate": 0.5, "chance": 3 / 9, "median_abs_offset": 0.75, "cost_at_truth": 1.75,
                   "cost_elsewhere": 2.5, "pixels": 4}  # per pixel 2.5, 2.5, 2.5, 3


@pytest.mark.parametrize("field, value", [("tau", 0), ("stride", 0), ("offset_step", 7.0), ("max_offset", float("inf"))])
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(LumimvsError, match=field):
        CostSweepConfig(**{field: value}).validate()


def test_run_on_a_reconstruction_and_its_errors(small_rec, tmp_path):
    cap, rec = small_rec
    doc = json.loads((cap / "capture.json").read_text())
    foot = 2.0  # mm: about a pixel of these 123 x 90 views
    cfg = CostSweepConfig(max_offset=6 * foot, offset_step=foot / 2, tau=foot, stride=2, view_step=3)
    out = run(rec, cap, cfg)
    assert out["field_points"].shape == (len(out["field_signed"]), 3)
    assert len(out["field_signed"]) >= out["pixels"] - 5  # only pixels invalid at every offset drop out
    assert np.median(np.abs(out["field_signed"])) <= foot  # hits: the field is near zero
    with_mean = run(rec, cap, cfg, patchmatch={"mean_sigma": 0.5})  # photos: the reconstruction had NCC only
    assert with_mean["cost_at_truth"] > out["cost_at_truth"]  # the mean term adds its share
    with pytest.raises(LumimvsError, match="no PatchMatch setting mean_sgima"):
        run(rec, cap, cfg, patchmatch={"mean_sgima": 0.0})
    assert sorted(out["per_view"]) == [f"{v:02d}" for v in range(0, len(doc["views"]), 3)]
    assert out["pixels"] > 100
    assert out["hit_rate"] > 2 * out["chance"]  # full-on photos of a painted object pin the depth
    bare = tmp_path / "CAP"
    shutil.copytree(cap, bare)
    shutil.rmtree(bare / "gt")
    with pytest.raises(FormatError, match="depth.npy"):
        run(rec, bare, cfg)
    other = tmp_path / "OTHER"
    shutil.copytree(cap, other)
    (other / "capture.json").write_text(json.dumps(doc, indent=1))  # the same content, other bytes
    with pytest.raises(LumimvsError, match="another capture"):
        run(rec, other, cfg)
    with pytest.raises(FormatError, match="reconstruct.json"):
        run(tmp_path, cap, cfg)
