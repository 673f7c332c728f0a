"""``lumimvs evaluate`` never replaces an earlier evaluation's files without ``--overwrite``."""

import json

import pytest
from helpers import SMALL_CAPTURE

from lumimvs.capture.simulate import SimulateConfig, run
from lumimvs.cli import main
from lumimvs.evaluate.against_gt import OUTPUTS, ground_truth
from lumimvs.io.ply import write_points_ply


@pytest.fixture(scope="module")
def capture_and_points(tmp_path_factory):
    root = tmp_path_factory.mktemp("evalout")
    cap = run(SimulateConfig(scene="glossy-blob", patterns=("fullon",), **{**SMALL_CAPTURE, "views": 2}), root / "cap",
              progress=False)
    pts = ground_truth(cap).visible[::7]
    return cap, write_points_ply(root / "a.ply", pts), write_points_ply(root / "b.ply", pts[: len(pts) // 2])


@pytest.mark.parametrize("name", OUTPUTS)
def test_an_earlier_evaluation_is_kept_without_overwrite(capture_and_points, tmp_path, capsys, name):
    cap, a, b = capture_and_points
    out = tmp_path / "ev"
    assert main(["evaluate", str(a), "--gt", str(cap), "--out", str(out)]) == 0
    first = {n: (out / n).read_bytes() for n in OUTPUTS}
    for n in OUTPUTS:
        if n != name:
            (out / n).unlink()                                     # any one of them is enough to refuse
    capsys.readouterr()
    assert main(["evaluate", str(b), "--gt", str(cap), "--out", str(out), "--tau", "2"]) == 2
    err = capsys.readouterr().err
    assert name in err and "--overwrite" in err and "Traceback" not in err
    assert (out / name).read_bytes() == first[name] and sorted(p.name for p in out.iterdir()) == [name]
    assert main(["evaluate", str(b), "--gt", str(cap), "--out", str(out), "--tau", "2", "--overwrite"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["tau"] == [2.0] and m["made_from"]["points"]["path"] == str(b)
    assert len(m["made_from"]["points"]["points_sha256"]) == 64


@pytest.mark.parametrize("tau", ["nan", "0", "-1", "inf"])
def test_bad_tau_is_refused(capture_and_points, tmp_path, capsys, tau):
    cap, a, _ = capture_and_points
    assert main(["evaluate", str(a), "--gt", str(cap), "--out", str(tmp_path / "ev"), "--tau", tau]) == 2
    err = capsys.readouterr().err
    assert "--tau" in err and "Traceback" not in err and not (tmp_path / "ev").exists()
