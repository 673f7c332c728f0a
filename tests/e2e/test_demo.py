"""The demo pipeline end to end on a tiny configuration: the learned features beat full-on photos
in completeness on the textureless glossy scene."""

import json

import pytest
from pinned_runs import TINY_DEMO

from lumimvs.cli import main
from lumimvs.demo import DemoConfig, run_demo
from lumimvs.pipeline import LEARNED_FEATURES_MEAN_SIGMA


@pytest.mark.slow
def test_tiny_demo(tiny_demo):
    out, last = tiny_demo  # run_demo(out, DemoConfig(**TINY_DEMO)) in a child process (conftest.py)
    report = out / "report.md"
    assert json.loads(report.read_text().strip().splitlines()[-1]) == last  # what it printed
    assert last["tau"] == 2.5 and set(last["results"]) == {"glossy-blob"}
    r = last["results"]["glossy-blob"]
    assert set(r) == {"features", "fullon", "albedo-normal"}
    for m in r.values():
        assert set(m) == {"accuracy", "completeness", "fscore"} and all(0 <= v <= 1 for v in m.values())
    # a pixel is ~2.4 mm here; full-on photos of a textureless object give stereo little to match
    assert r["features"]["completeness"] > r["fullon"]["completeness"], r
    assert r["features"]["completeness"] > 0.25 and r["features"]["accuracy"] > 0.8, r
    for name in ("inputs.png", "depth.png", "clouds.png", "errors.png", "demo.json", "features/points.ply"):
        assert (out / name).stat().st_size > 0, name
    # the window-mean term is on for the learned features and off (NCC, as COLMAP) for photos
    used = {m: json.loads((out / m / "reconstruct.json").read_text())["patchmatch"]["mean_sigma"] for m in r}
    assert used == {"features": LEARNED_FEATURES_MEAN_SIGMA, "fullon": 0.0, "albedo-normal": 0.0}
    # a rerun resumes everything (no re-simulation, no re-matching) and reports the same numbers
    clouds = {m: (out / m / "points.ply").read_bytes() for m in r}
    mesh = out / "features" / "mesh.ply"
    made = mesh.stat().st_mtime_ns
    run_demo(out, DemoConfig(**TINY_DEMO), progress=False)
    assert json.loads(report.read_text().strip().splitlines()[-1]) == last
    assert {m: (out / m / "points.ply").read_bytes() for m in r} == clouds
    # the same cloud again: its mesh and the mesh's evaluation (most of a small demo's time) are kept
    assert mesh.stat().st_mtime_ns == made
    assert json.loads((out / "features" / "mesh_metrics.json").read_text())["spacing"] == min(TINY_DEMO["taus"]) / 2


def test_demo_refuses_another_scene_in_the_same_folder(tmp_path, capsys):
    cfg = DemoConfig(scene="glossy-blob", scale=1 / 64, views=2, methods=("fullon",), simulate={"shadows": False, "supersample": 1})
    from lumimvs.demo import simulate_capture

    simulate_capture(cfg, tmp_path / "capture", progress=False)
    assert main(["demo", "--out", str(tmp_path), "--scene", "painted-egg", "--scale", str(1 / 64), "--views", "2"]) == 2
    assert "other settings" in capsys.readouterr().err
