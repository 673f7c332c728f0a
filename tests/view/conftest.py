"""A small simulated capture, its reconstruction and mesh, for the viewer's tests."""

import pytest
import torch


@pytest.fixture(scope="session")
def view_rec(tmp_path_factory):
    """``(capture, rec)``: the painted egg (textured, so full-on stereo matches it) seen by 12 views
    of 123 x 90 pixels, reconstructed with ``--method fullon``, evaluated (``errors.ply``) and meshed."""
    from lumimvs.capture.simulate import SimulateConfig
    from lumimvs.capture.simulate import run as simulate
    from lumimvs.evaluate.against_gt import evaluate_reconstruction
    from lumimvs.features.transform import FeatureConfig
    from lumimvs.pipeline import ReconstructConfig, run

    root = tmp_path_factory.mktemp("view")
    cap, rec = root / "CAP", root / "REC"
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        simulate(SimulateConfig(scene="painted-egg", rig="lightstage-lite", scale=0.03, views=12, patterns=("fullon", "faces"),
                                supersample=1, shadows=False, noise=False), cap, progress=False)
        run(ReconstructConfig(features=FeatureConfig(method="fullon")), cap, rec, progress=False)
    finally:
        torch.set_num_threads(n)
    evaluate_reconstruction(rec / "points.ply", cap, [1.5], out_dir=rec / "eval")
    from lumimvs.cli import main

    assert main(["mesh", str(rec), "--depth", "6"]) == 0
    return cap, rec
