"""The feature-method registry: a method added as one file is listed, validated and reconstructed
through ``lumimvs reconstruct`` with nothing else changed."""

import importlib
import json
import subprocess
import sys

import pytest

from lumimvs.cli import main
from lumimvs.errors import LumimvsError
from lumimvs.features.registry import (
    VIEW_INVARIANT_MEAN_SIGMA,
    FeatureMethod,
    MethodChoice,
    get_method,
    method_names,
    register,
    unregister,
)
from lumimvs.features.transform import FeatureConfig
from lumimvs.mvs.patchmatch import PatchMatchConfig
from lumimvs.pipeline import resolve_patchmatch


@pytest.fixture
def gradient():
    module = importlib.import_module("gradient_method")  # registers on first import
    register(module.GradientMagnitude)  # again after an earlier test's unregister (the same class: allowed)
    yield module.GradientMagnitude
    unregister("test-gradient")


def test_adapted_features_is_known_without_importing_the_adaptation():
    """A fresh process: ``reconstruct --method adapted-features --model REC/adapt/round_N/model``
    must not depend on someone having imported ``lumimvs.adapt`` first."""
    code = "from lumimvs.features.registry import method_names; print(','.join(method_names()))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().split(",") == ["features", "fullon", "albedo-normal", "oracle", "adapted-features"]


def test_builtin_methods_and_their_properties():
    assert method_names()[:4] == ("features", "fullon", "albedo-normal", "oracle")
    assert get_method("features").uses_model and get_method("features").always_pca
    assert [get_method(m).mean_sigma for m in ("features", "oracle")] == [VIEW_INVARIANT_MEAN_SIGMA] * 2
    assert [get_method(m).mean_sigma for m in ("fullon", "albedo-normal")] == [0.0, 0.0]
    assert resolve_patchmatch(PatchMatchConfig(), "oracle").mean_sigma == VIEW_INVARIANT_MEAN_SIGMA
    assert resolve_patchmatch(PatchMatchConfig(mean_sigma=0.1), "oracle").mean_sigma == 0.1
    with pytest.raises(LumimvsError, match="unknown method 'nope'; use one of features, fullon"):
        get_method("nope")
    with pytest.raises(LumimvsError, match="unknown method 'nope'"):
        FeatureConfig(method="nope").validate()


def test_a_name_is_registered_once():
    class Other(FeatureMethod):
        name = "fullon"

    with pytest.raises(ValueError, match="already registered"):
        register(Other)
    with pytest.raises(TypeError, match="name"):
        register(type("Nameless", (FeatureMethod,), {}))
    assert type(get_method("fullon")).__name__ == "FullOn"


def test_a_registered_method_is_a_choice(gradient):
    assert "test-gradient" in MethodChoice().choices
    FeatureConfig(method="test-gradient").validate()
    assert resolve_patchmatch(PatchMatchConfig(), "test-gradient").mean_sigma == 0.25
    unregister("test-gradient")
    assert "test-gradient" not in MethodChoice().choices


@pytest.fixture(scope="module")
def small_capture(tmp_path_factory):
    from lumimvs.capture.simulate import SimulateConfig
    from lumimvs.capture.simulate import run as simulate

    out = tmp_path_factory.mktemp("registry") / "egg"
    simulate(SimulateConfig(scene="painted-egg", rig="lightstage-lite", scale=1 / 32, views=12, supersample=1,
                            shadows=False, noise=False, file_type="tiff", patterns=("fullon",)), out, progress=False)
    return out


def test_a_one_file_method_reconstructs_through_the_cli(gradient, small_capture, tmp_path, capsys):
    rec = tmp_path / "rec"
    assert main(["reconstruct", str(small_capture), "--out", str(rec), "--method", "test-gradient",
                 "--window-radius", "3", "--iterations", "3", "--no-geom"]) == 0
    assert "points.ply" in capsys.readouterr().out
    doc = json.loads((rec / "reconstruct.json").read_text())
    assert doc["features"]["method"] == "test-gradient" and doc["points"] > 0
    assert doc["patchmatch"]["mean_sigma"] == 0.25  # the method's own property, not an if-chain elsewhere
    assert json.loads((rec / "features" / "config.json").read_text())["channels"] == 2
