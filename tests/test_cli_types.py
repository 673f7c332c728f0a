"""One validation layer: bad numbers and unusable output paths are refused by every command before
any work, as one line naming the option, exit status 2, no traceback, nothing written."""

import os

import pytest

from lumimvs.cli import main
from lumimvs.cli_types import SCALE, VIEWS, check_number
from lumimvs.errors import LumimvsError

OUT = "OUT"  # replaced by a fresh path in tmp_path

BAD_NUMBERS = [
    (["simulate", "--rig", "lightstage-lite", "--scale", "0", "--out", OUT], "--scale"),
    (["simulate", "--rig", "lightstage-lite", "--scale", "nan", "--out", OUT], "--scale"),
    (["simulate", "--rig", "lightstage-lite", "--scale", "1.5", "--out", OUT], "--scale"),
    (["simulate", "--rig", "lightstage-lite", "--views", "0", "--out", OUT], "--views"),
    (["simulate", "--rig", "lightstage-lite", "--views", "1", "--out", OUT], "--views"),
    (["simulate", "--rig", "lightstage-lite", "--views", "1000000000", "--out", OUT], "360"),
    (["simulate", "--rig", "lightstage-lite", "--supersample", "0", "--out", OUT], "--supersample"),
    (["simulate", "--rig", "lightstage-lite", "--seed", "-1", "--out", OUT], "--seed"),
    (["rig", "export", "lightstage-lite", "--scale", "-1", "--out", OUT], "--scale"),
    (["rig", "show", "lightstage-lite", "--scale", "inf"], "--scale"),
    (["demo", "--scale", "0", "--out", OUT], "--scale"),
    (["demo", "--views", "1", "--out", OUT], "--views"),
    (["features", "cap", "--out", OUT, "--pca", "0"], "--pca"),
    (["features", "cap", "--out", OUT, "--batch", "-5"], "--batch"),
    (["reconstruct", "cap", "--out", OUT, "--window-radius", "-1"], "--window-radius"),
    (["reconstruct", "cap", "--out", OUT, "--iterations", "-2"], "--iterations"),
    (["reconstruct", "cap", "--out", OUT, "--mean-sigma", "nan"], "--mean-sigma"),
    (["reconstruct", "cap", "--out", OUT, "--cost-truncation", "inf"], "--cost-truncation"),
    (["evaluate", "p.ply", "--gt", "cap", "--out", OUT, "--tau", "nan"], "--tau"),
    (["diligent", "reconstruct", "--root", "r", "--object", "o", "--out", OUT, "--pca", "0"], "--pca"),
    (["diligent", "evaluate", "--root", "r", "--object", "o", "--points", "p", "--out", OUT, "--tau", "nan"], "--tau"),
    (["diligent", "train", "--root", "r", "--object", "o", "--out", OUT, "--noise", "nan"], "--noise"),
]


def _run(argv, capsys):
    rc = main(argv)
    captured = capsys.readouterr()
    return rc, captured.out + captured.err


@pytest.mark.parametrize("argv, option", BAD_NUMBERS, ids=[" ".join(a[:1] + a[-2:]) for a, _ in BAD_NUMBERS])
def test_bad_numbers_are_refused(argv, option, tmp_path, capsys):
    out = tmp_path / "out"
    rc, text = _run([str(out) if a == OUT else a for a in argv], capsys)
    assert rc == 2 and option in text and "Traceback" not in text
    assert not out.exists()


#: every command that writes, with the output it writes (a folder, or a file for the rig commands)
WRITERS = [
    (["simulate", "--rig", "lightstage-lite", "--scale", "0.03", "--views", "2", "--out", OUT], True),
    (["demo", "--out", OUT], True),
    (["features", "cap", "--out", OUT], True),
    (["reconstruct", "cap", "--out", OUT], True),
    (["evaluate", "p.ply", "--gt", "cap", "--out", OUT], True),
    (["diligent", "synth", "--object", "o", "--out", OUT], True),
    (["diligent", "reconstruct", "--root", "r", "--object", "o", "--out", OUT], True),
    (["diligent", "evaluate", "--root", "r", "--object", "o", "--points", "p", "--out", OUT], True),
    (["diligent", "train", "--root", "r", "--object", "o", "--out", OUT], True),
    (["rig", "export", "lightstage-lite", "--out", OUT], False),
    (["rig", "plot", "lightstage-lite", "--out", OUT], False),
]
IDS = [" ".join(a[:2]) for a, _ in WRITERS]


@pytest.mark.parametrize("argv, folder", WRITERS, ids=IDS)
def test_an_output_that_is_the_wrong_kind_is_refused(argv, folder, tmp_path, capsys):
    wrong = tmp_path / "wrong"
    if folder:
        wrong.write_text("a file")
    else:
        wrong.mkdir()
    rc, text = _run([str(wrong) if a == OUT else a for a in argv], capsys)
    assert rc == 2 and "--out" in text and str(wrong) in text and "Traceback" not in text
    assert ("existing file" if folder else "existing folder") in text
    assert (wrong.read_text() == "a file") if folder else not any(wrong.iterdir())


@pytest.mark.parametrize("argv, folder", WRITERS, ids=IDS)
def test_an_output_below_a_file_is_refused(argv, folder, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    target = tmp_path / "file" / "sub" / ("out" if folder else "out.json")
    rc, text = _run([str(target) if a == OUT else a for a in argv], capsys)
    assert rc == 2 and "--out" in text and "is a file, not a folder" in text and "Traceback" not in text


@pytest.mark.parametrize("argv, folder", WRITERS, ids=IDS)
def test_an_unwritable_output_is_refused(argv, folder, tmp_path, capsys, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if os.fspath(p) == str(locked) else real(p, mode))
    target = locked / ("out" if folder else "out.json")
    rc, text = _run([str(target) if a == OUT else a for a in argv], capsys)
    assert rc == 2 and "not writable" in text and str(locked) in text and "Traceback" not in text
    assert not any(locked.iterdir())


def test_config_fields_follow_the_options():
    check_number("X", "scale", 0.5, SCALE)
    check_number("X", "views", None, VIEWS, optional=True)
    for bad in (0, -1, float("nan"), float("inf"), 2.0, "0.5", True):
        with pytest.raises(LumimvsError, match="X: field 'scale'"):
            check_number("X", "scale", bad, SCALE)
    with pytest.raises(LumimvsError, match="field 'views': expected an integer"):
        check_number("X", "views", 3.0, VIEWS)
    from lumimvs.capture.simulate import SimulateConfig, run
    from lumimvs.demo import DemoConfig, run_demo

    with pytest.raises(LumimvsError, match="SimulateConfig: field 'scale'"):
        run(SimulateConfig(rig="lightstage-lite", scale=0.0), "never-written")
    with pytest.raises(LumimvsError, match="DemoConfig: field 'views'"):
        run_demo("never-written", DemoConfig(views=1))
    assert not os.path.exists("never-written")
