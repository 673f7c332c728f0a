"""The shared small reconstruction (``small_rec``, tests/conftest.py), evaluated and meshed for the viewer's tests."""

import shutil

import pytest


@pytest.fixture(scope="session")
def view_rec(small_rec, tmp_path_factory):
    """``(capture, rec)``: a copy of ``small_rec``'s reconstruction with ``eval/errors.ply`` and ``mesh.ply``."""
    from lumimvs.cli import main
    from lumimvs.evaluate.against_gt import evaluate_reconstruction

    cap, base = small_rec
    rec = tmp_path_factory.mktemp("view") / "REC"
    shutil.copytree(base, rec)
    evaluate_reconstruction(rec / "points.ply", cap, [1.5], out_dir=rec / "eval")
    assert main(["mesh", str(rec), "--depth", "6"]) == 0
    return cap, rec
