"""End to end on a tiny capture: simulate -> features -> PatchMatch -> fusion -> evaluate."""

import dataclasses
import hashlib
import json
import os

import numpy as np
import pytest

from lumimvs.capture.simulate import SimulateConfig
from lumimvs.capture.simulate import run as simulate
from lumimvs.cli import main
from lumimvs.errors import LumimvsError
from lumimvs.evaluate.against_gt import evaluate_reconstruction
from lumimvs.features.transform import FeatureConfig
from lumimvs.mvs.patchmatch import PatchMatchConfig
from lumimvs.pipeline import ReconstructConfig, run


@pytest.fixture(scope="module")
def textured_capture(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e") / "egg"
    # a textured object seen by 12 views of 128 x 94 pixels: ordinary stereo can match it
    simulate(SimulateConfig(scene="painted-egg", rig="lightstage-lite", scale=1 / 32, views=12, supersample=1,
                            shadows=False, noise=False, file_type="tiff", patterns=("fullon",)), out, progress=False)
    return out


@pytest.mark.slow
def test_fullon_reconstruction_of_a_textured_object(textured_capture, tmp_path, capsys):
    pm = PatchMatchConfig(window_radius=3, num_iterations=3)
    cfg = ReconstructConfig(features=FeatureConfig(method="fullon"), patchmatch=pm)
    ply = run(cfg, textured_capture, tmp_path / "rec", progress=False)
    m = evaluate_reconstruction(ply, textured_capture, taus=[2.5, 5.0], out_dir=tmp_path / "rec")
    # a pixel footprint is ~2.4 mm here: most points within one footprint, most of the seen surface covered
    assert m["n_points"] > 200
    assert m["accuracy"][0] > 0.8 and m["completeness"][1] > 0.6, m
    for f in ("metrics.json", "errors.ply", "errors.png", "reconstruct.json", "mvs/depth/00.npy", "mvs/preview/00_depth.png"):
        assert (tmp_path / "rec" / f).exists(), f
    # rerun: every stage is found finished, and the cloud is kept as it is (not even rewritten)
    before, stamp = ply.read_bytes(), ply.stat().st_mtime_ns
    assert run(cfg, textured_capture, tmp_path / "rec", progress=False).read_bytes() == before
    assert ply.stat().st_mtime_ns == stamp
    fused = json.loads((tmp_path / "rec" / "fusion.json").read_text())
    assert fused["points"] == m["n_points"] and fused["points_sha256"] == hashlib.sha256(before).hexdigest()
    # other fusion settings, a changed depth map or a damaged cloud fuse again
    looser = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, min_num_pixels=cfg.fusion.min_num_pixels + 1))
    assert run(looser, textured_capture, tmp_path / "rec", progress=False).read_bytes() != before
    assert run(cfg, textured_capture, tmp_path / "rec", progress=False).read_bytes() == before
    stamp = ply.stat().st_mtime_ns
    depth = tmp_path / "rec" / "mvs" / "depth" / "04.npy"
    os.utime(depth, ns=(depth.stat().st_atime_ns, depth.stat().st_mtime_ns + 10**9))
    assert run(cfg, textured_capture, tmp_path / "rec", progress=False).read_bytes() == before
    assert ply.stat().st_mtime_ns != stamp
    ply.write_bytes(before[:-12])
    assert run(cfg, textured_capture, tmp_path / "rec", progress=False).read_bytes() == before
    settings = tmp_path / "rec" / "mvs" / "patchmatch.json"  # as an older lumimvs wrote it, without later options
    old = json.loads(settings.read_text())
    settings.write_text(json.dumps({k: v for k, v in old.items() if k not in ("view_selection", "cost_truncation")}))
    assert run(cfg, textured_capture, tmp_path / "rec", progress=False).read_bytes() == before
    # ... but not with other settings: the folder's maps and features were made with these
    other = ReconstructConfig(features=FeatureConfig(method="fullon"), patchmatch=PatchMatchConfig(window_radius=2, num_iterations=3))
    with pytest.raises(LumimvsError, match=r"patchmatch.json: made with other settings \(window_radius: 3 -> 2\)"):
        run(other, textured_capture, tmp_path / "rec", progress=False)
    with pytest.raises(LumimvsError, match=r"features/config.json: made with other settings \(pca_components"):
        run(ReconstructConfig(features=FeatureConfig(method="fullon", pca_components=2), patchmatch=pm),
            textured_capture, tmp_path / "rec", progress=False)
    (tmp_path / "rec" / "mvs" / "patchmatch.json").unlink()  # maps whose settings nobody recorded
    with pytest.raises(LumimvsError, match="older lumimvs"):
        run(cfg, textured_capture, tmp_path / "rec", progress=False)
    assert ply.read_bytes() == before
    capsys.readouterr()
    assert main(["evaluate", str(ply), "--gt", str(textured_capture), "--tau", "2.5", "--json", "--overwrite"]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(last) >= {"accuracy", "completeness", "fscore", "tau", "n_points"}
    assert last["accuracy"] == pytest.approx(m["accuracy"][0])


def test_evaluate_errors(textured_capture, tmp_path, capsys):
    from lumimvs.io.ply import write_points_ply

    write_points_ply(tmp_path / "empty.ply", np.zeros((0, 3)))
    assert main(["evaluate", str(tmp_path / "empty.ply"), "--gt", str(textured_capture)]) == 2
    assert "empty.ply" in capsys.readouterr().err
    write_points_ply(tmp_path / "one.ply", np.zeros((1, 3)))
    assert main(["evaluate", str(tmp_path / "one.ply"), "--gt", str(tmp_path)]) == 2
    assert "gt" in capsys.readouterr().err


def test_reconstruct_cli_passes_the_source_rules(textured_capture, tmp_path):
    rec = tmp_path / "rec"
    assert main(["reconstruct", str(textured_capture), "--out", str(rec), "--method", "fullon", "--window-radius", "3",
                 "--iterations", "3", "--top-k-views", "2", "--view-selection", "pixel",
                 "--cost-truncation", "1.5"]) == 0
    pm = json.loads((rec / "reconstruct.json").read_text())["patchmatch"]
    assert (pm["top_k_views"], pm["view_selection"], pm["cost_truncation"]) == (2, "pixel", 1.5)
    assert main(["reconstruct", str(textured_capture), "--out", str(tmp_path / "r2"), "--view-selection", "best"]) == 2


def _quick(method="fullon"):
    return ReconstructConfig(features=FeatureConfig(method=method),
                             patchmatch=PatchMatchConfig(window_radius=2, num_iterations=1, geom_consistency=False))


def _run_stages(cfg, capture, rec):
    """features + PatchMatch (+ fusion, which may find nothing with one iteration: the maps are what counts)."""
    try:
        run(cfg, capture, rec, progress=False)
    except LumimvsError as e:
        assert "fusion produced no points" in str(e)


def test_maps_of_another_capture_are_refused_at_every_stage(textured_capture, tmp_path, capsys):
    import os
    import shutil

    from lumimvs.features.transform import run as run_features

    other = tmp_path / "other"
    shutil.copytree(textured_capture, other)                       # the same photos (times kept) ...
    photo = other / "views" / "03" / "fullon.tif"
    st = photo.stat()
    os.utime(photo, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # ... but one re-taken: another capture
    rec = tmp_path / "rec"
    cfg = _quick()
    _run_stages(cfg, textured_capture, rec)
    maps = {p: p.read_bytes() for p in sorted((rec / "mvs").rglob("*.npy"))}
    with pytest.raises(LumimvsError, match=r"features/config.json: made from other inputs .*photo files"):
        run(cfg, other, rec, progress=False)
    # the features redone from the other capture: the depth maps of the first one are then the stale part
    run_features(cfg.features, other, rec, overwrite=True, progress=False)
    with pytest.raises(LumimvsError, match=r"mvs/patchmatch.json: made from other inputs .*photo files"):
        run(cfg, other, rec, progress=False)
    assert {p: p.read_bytes() for p in sorted((rec / "mvs").rglob("*.npy"))} == maps
    capsys.readouterr()
    assert main(["reconstruct", str(other), "--out", str(rec), "--method", "fullon", "--window-radius", "2",
                 "--iterations", "1", "--no-geom"]) == 2
    err = capsys.readouterr().err
    assert "patchmatch.json: made from other inputs" in err and "Traceback" not in err


def test_the_rigs_working_volume_bounds_the_depths(textured_capture, tmp_path):
    """PatchMatch's depth range comes from the capture's rig.json, not from PatchMatchConfig's defaults."""
    import shutil

    cap = tmp_path / "cap"
    shutil.copytree(textured_capture, cap)
    rig = json.loads((cap / "rig.json").read_text())
    rig["working_volume"] = {"min": [-40.0, -40.0, 0.0], "max": [40.0, 40.0, 90.0]}
    (cap / "rig.json").write_text(json.dumps(rig))
    rec = tmp_path / "rec"
    _run_stages(_quick(), cap, rec)
    pm = json.loads((rec / "mvs" / "patchmatch.json").read_text())
    assert pm["working_volume_min"] == [-40.0, -40.0, 0.0] and pm["working_volume_max"] == [40.0, 40.0, 90.0]
    # the depths found lie in the range of the rig's volume swept around the turntable axis
    from lumimvs.capture.format import load_capture
    from lumimvs.mvs.patchmatch import depth_range_from_volume
    from lumimvs.pipeline import cams_from_object

    cams = cams_from_object(load_capture(cap))
    for v in (0, 5):
        lo, hi = depth_range_from_volume(cams[v], (-40.0, -40.0, 0.0), (40.0, 40.0, 90.0))
        d = np.load(rec / "mvs" / "photometric" / "depth" / f"{v:02d}.npy")
        assert d[d > 0].min() >= lo - 1e-3 and d[d > 0].max() <= hi + 1e-3
        wide = depth_range_from_volume(cams[v], (-75.0, -75.0, -30.0), (75.0, 75.0, 120.0))
        assert wide[0] < lo - 1 and wide[1] > hi + 1                # the default range would be wider


@pytest.mark.slow
def test_features_from_reruns_the_stereo_on_the_same_maps(textured_capture, tmp_path, capsys):
    import dataclasses
    import os
    import shutil

    cfg = ReconstructConfig(features=FeatureConfig(method="fullon"),
                            patchmatch=PatchMatchConfig(window_radius=3, num_iterations=2, geom_consistency=False))
    seed1 = dataclasses.replace(cfg, patchmatch=dataclasses.replace(cfg.patchmatch, seed=1))
    first, taken, fresh = tmp_path / "first", tmp_path / "taken", tmp_path / "fresh"
    run(cfg, textured_capture, first, progress=False)
    ply = run(seed1, textured_capture, taken, progress=False, features_from=first)
    # the maps are the first run's files, the stereo redone: the same points as a run from scratch with seed 1
    assert os.path.samefile(first / "features" / "00.npy", taken / "features" / "00.npy")
    assert ply.read_bytes() == run(seed1, textured_capture, fresh, progress=False).read_bytes()
    depth = "mvs/photometric/depth/00.npy"
    assert not np.array_equal(np.load(first / depth), np.load(taken / depth))
    assert json.loads((taken / "reconstruct.json").read_text())["features_from"] == str(first.resolve())
    assert run(seed1, textured_capture, taken, progress=False, features_from=first).read_bytes() == ply.read_bytes()
    # refused: nothing to take, other maps in --out, --overwrite, the maps of another capture
    with pytest.raises(LumimvsError, match="no finished feature maps"):
        run(seed1, textured_capture, tmp_path / "x", progress=False, features_from=tmp_path / "nothing")
    (tmp_path / "y" / "features").mkdir(parents=True)
    (tmp_path / "y" / "features" / "config.json").write_text("{}")
    with pytest.raises(LumimvsError, match="already has other feature maps"):
        run(seed1, textured_capture, tmp_path / "y", progress=False, features_from=first)
    with pytest.raises(LumimvsError, match="--overwrite"):
        run(seed1, textured_capture, tmp_path / "z", overwrite=True, progress=False, features_from=first)
    other = tmp_path / "other"
    shutil.copytree(textured_capture, other)
    photo = other / "views" / "03" / "fullon.tif"
    os.utime(photo, ns=(photo.stat().st_atime_ns, photo.stat().st_mtime_ns + 10**9))  # re-taken: another capture
    with pytest.raises(LumimvsError, match=r"features/config.json: made from other inputs"):
        run(seed1, other, tmp_path / "w", progress=False, features_from=first)
    assert not (tmp_path / "w").exists()  # refused before anything was taken
    capsys.readouterr()
    assert main(["reconstruct", str(textured_capture), "--out", str(tmp_path / "v"), "--method", "fullon",
                 "--features-from", str(first), "--adapt"]) == 2
    assert "--adapt" in capsys.readouterr().err
