"""End to end on a tiny capture: simulate -> features -> PatchMatch -> fusion -> evaluate."""

import json

import numpy as np
import pytest

from lumimvs.capture.simulate import SimulateConfig, run as simulate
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
    # rerun: every stage is found finished, the points are rewritten identically
    before = ply.read_bytes()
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
