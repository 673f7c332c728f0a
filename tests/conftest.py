import numpy as np
import pytest
import torch


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def small_rec(tmp_path_factory):
    """``(capture, rec)``: the painted egg (textured, so full-on stereo matches it) seen by 12 views
    of 123 x 90 pixels, reconstructed with ``--method fullon`` (~20 s on 2 cores)."""
    from lumimvs.capture.simulate import SimulateConfig
    from lumimvs.capture.simulate import run as simulate
    from lumimvs.features.transform import FeatureConfig
    from lumimvs.pipeline import ReconstructConfig, run

    root = tmp_path_factory.mktemp("export")
    cap, rec = root / "CAP", root / "REC"
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        simulate(SimulateConfig(scene="painted-egg", rig="lightstage-lite", scale=0.03, views=12, patterns=("fullon", "faces"),
                                supersample=1, shadows=False, noise=False), cap, progress=False)
        run(ReconstructConfig(features=FeatureConfig(method="fullon")), cap, rec, progress=False)
    finally:
        torch.set_num_threads(n)
    return cap, rec


def pytest_collection_modifyitems(config, items):
    """Skip ``gpu``-marked tests where torch sees no CUDA device."""
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)
