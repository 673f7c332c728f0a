"""NetworkConfig.input_scale: the fixed factor on the measurements entering the MLPs."""

from __future__ import annotations

import math

import pytest
import torch

from lumimvs.errors import FormatError
from lumimvs.model import FeatureNet, NetworkConfig, load_model, save_model


def test_default_is_sqrt_leds_and_one_in_raw_mode():
    assert NetworkConfig(n_leds=1536).effective_input_scale == pytest.approx(math.sqrt(1536))
    assert NetworkConfig(raw_inputs=96).effective_input_scale == 1.0
    assert NetworkConfig(n_leds=1536, input_scale=2.5).effective_input_scale == 2.5
    for bad in (0, -1.0, float("nan"), "big", True):
        with pytest.raises(FormatError, match="input_scale"):
            NetworkConfig(n_leds=10, input_scale=bad)


def test_scale_acts_on_the_sensitive_mlp_input_only():
    torch.manual_seed(0)
    net = FeatureNet(NetworkConfig(n_leds=64, input_scale=7.0)).eval()
    torch.manual_seed(0)
    plain = FeatureNet(NetworkConfig(n_leds=64, input_scale=1.0)).eval()
    x = torch.rand(5, 64) / 64
    v = torch.tensor([0.6, 0.8])
    # measurements stay physical (what exported patterns rebuild)
    ms, mi = net.measure(x)
    assert torch.allclose(torch.cat([ms, mi], -1), x @ net.pattern_matrix().T)
    assert torch.allclose(net.features_from_measurements(ms, mi, v, "sensitive"),
                          plain.features_from_measurements(ms * 7.0, mi, v, "sensitive"), atol=1e-6)
    # the insensitive branch normalises its measurements: the scale does not matter there
    assert torch.allclose(net.features_from_measurements(ms, mi, v, "insensitive"),
                          plain.features_from_measurements(ms, mi, v, "insensitive"), atol=1e-6)


def test_scale_survives_save_and_load(tmp_path):
    net = FeatureNet(NetworkConfig(n_leds=32, input_scale=3.0))
    save_model(net, tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert back.config.input_scale == 3.0
    x = torch.rand(2, 32)
    assert torch.equal(back(x, torch.tensor([1.0, 0.0])), net.eval()(x, torch.tensor([1.0, 0.0])))
