import pytest
from helpers import SMALL_CAPTURE as SMALL

from lumimvs.capture.simulate import SimulateConfig, run


@pytest.fixture(scope="session")
def small_capture(tmp_path_factory):
    """A 4-view float capture of the glossy blob under full-on and face patterns (no noise)."""
    out = tmp_path_factory.mktemp("cap") / "blob"
    run(SimulateConfig(scene="glossy-blob", patterns=("fullon", "faces"), **SMALL), out, progress=False)
    return out
