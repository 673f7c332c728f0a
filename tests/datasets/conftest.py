import pytest

from lumimvs.cli import main


@pytest.fixture(scope="session")
def egg_root(tmp_path_factory):
    """A tiny virtual DiLiGenT-MV root: the textured painted-egg, 12 views of 64 x 54, no noise
    (written once through the CLI; tests must not modify it, copy it first)."""
    r = tmp_path_factory.mktemp("egg")
    assert main(["diligent", "synth", "--out", str(r), "--object", "egg", "--scene", "painted-egg",
                 "--size", "64", "54", "--views", "12", "--no-noise", "--quiet"]) == 0
    return r
