"""The physical photo-noise model: statistics against the closed form, gradients, config, wiring."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lumimvs.errors import FormatError
from lumimvs.model.network import FeatureNet, NetworkConfig
from lumimvs.model.patterns import PatternLayer, split_patterns
from lumimvs.model.sensor_noise import SensorNoiseConfig, noisy_measurements, photo_values


def _setup(n=4, L=48, m=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    lum = torch.rand(n, L, generator=g, dtype=torch.float64) / L
    lum[1] *= 3.0  # one brighter point sets most exposures
    W = torch.randn(m, L, generator=g, dtype=torch.float64)
    return lum, W / W.norm(dim=1, keepdim=True)


def _closed_form(lum, W, cfg):
    """Mean and variance of the rebuilt measurements from split_patterns (numpy), independently of
    the module's own bookkeeping: photos p = W_scaled . c, exposure = headroom * max over points."""
    pos, neg, sp, sn = split_patterns(W)
    c = lum.numpy()
    mean = c @ W.numpy().T
    var = np.zeros_like(mean)
    salt_mean = np.zeros_like(mean)
    for part, scale, sign in ((pos, sp, 1.0), (neg, sn, -1.0)):
        p = c @ part.T                                  # (n, m) photo values
        full = cfg.headroom * p.max(axis=0)             # (m,) exposure per photo
        u = p / full
        pix = u / cfg.full_well + (cfg.read_noise / cfg.full_well) ** 2 + (cfg.relative_sigma * u) ** 2
        if cfg.outlier_kind == "student_t":
            pix = pix + cfg.outlier_share * cfg.outlier_scale ** 2 * cfg.outlier_dof / (cfg.outlier_dof - 2)
        g2 = cfg.gain_sigma ** 2
        var += (scale * full) ** 2 * (g2 * u ** 2 + (1 + g2) * pix)
        salt_mean += sign * scale * full                # a salted photo reads full scale
    return mean, var, salt_mean


@pytest.mark.parametrize("cfg", [
    SensorNoiseConfig(full_well=400.0, read_noise=8.0),
    SensorNoiseConfig(full_well=1000.0, read_noise=3.0, headroom=1.5, relative_sigma=0.05, gain_sigma=0.04,
                      outlier_share=0.1, outlier_scale=0.05, outlier_dof=6),
], ids=["shot+read", "all terms"])
def test_mean_and_variance_match_the_closed_form(cfg):
    lum, W = _setup()
    D = 100_000
    gen = torch.Generator().manual_seed(1)
    x = lum.expand(D, *lum.shape)  # D draws of the same 4 points: the exposure is the same in every draw
    y = noisy_measurements(x, W, cfg, gen).numpy()
    mean, var, _ = _closed_form(lum, W, cfg)
    se = np.sqrt(var / D)
    assert np.all(np.abs(y.mean(0) - mean) < 5 * se)
    assert np.allclose(y.var(0), var, rtol=0.04)
    # the module's own helper agrees with the independent form
    P, scales = photo_values(lum, W)
    full = cfg.headroom * P.amax(0)
    u = P / full
    v = ((scales * full) ** 2 * cfg.photo_variance(u)).numpy()
    m = W.shape[0]
    assert np.allclose(v[:, :m] + v[:, m:], var, rtol=1e-10)


def test_noise_is_far_above_the_multiplicative_one_where_pos_and_neg_cancel():
    """A pattern whose positive and negative photos nearly cancel keeps little signal."""
    L = 40
    lum = torch.full((2, L), 1.0 / L, dtype=torch.float64)
    W = torch.ones(1, L, dtype=torch.float64)
    W[0, L // 2:] = -1.0
    W[0, 0] = 1.1  # rebuilt value 0.1 / L of photos of ~0.5 each
    W = W / W.norm()
    cfg = SensorNoiseConfig()
    mean, var, _ = _closed_form(lum, W, cfg)
    assert np.sqrt(var[0, 0]) / abs(mean[0, 0]) > 0.1  # > 10 x the 1 % of the multiplicative noise


def test_salt_moves_the_mean_towards_full_scale():
    lum, W = _setup()
    cfg = SensorNoiseConfig(outlier_share=0.2, outlier_kind="salt")
    D = 100_000
    y = noisy_measurements(lum.expand(D, *lum.shape), W, cfg, torch.Generator().manual_seed(2)).numpy()
    mean, _, salt = _closed_form(lum, W, cfg)
    # per photo: E = 0.8 * value + 0.2 * full scale
    pos, neg, sp, sn = split_patterns(W)
    want = np.zeros_like(mean)
    for part, scale, sign in ((pos, sp, 1.0), (neg, sn, -1.0)):
        p = lum.numpy() @ part.T
        full = cfg.headroom * p.max(0)
        want += sign * scale * (0.8 * p + 0.2 * full)
    assert np.allclose(y.mean(0), want, atol=0.02 * np.abs(salt).max())
    assert not np.allclose(y.mean(0), mean, atol=0.02 * np.abs(salt).max())


def test_gradcheck_of_the_reparameterised_path():
    lum, W = _setup(n=3, L=6, m=2, seed=3)
    cfg = SensorNoiseConfig(full_well=300.0, read_noise=5.0, relative_sigma=0.05, gain_sigma=0.05,
                            outlier_share=0.3, outlier_scale=0.05)

    def f(W, lum):
        return noisy_measurements(lum, W, cfg, torch.Generator().manual_seed(7))  # the same draws every call

    assert torch.autograd.gradcheck(f, (W.clone().requires_grad_(), lum.clone().requires_grad_()))
    # the noise depends on the patterns: its gradient is not that of the noiseless measurement
    Wg = W.clone().requires_grad_()
    f(Wg, lum).sum().backward()
    assert not torch.allclose(Wg.grad, lum.sum(0).expand_as(W))


def test_empty_negative_part_and_black_photos_stay_finite():
    lum, _ = _setup(n=3, L=8, m=2)
    W = torch.rand(2, 8, dtype=torch.float64, requires_grad=True)  # no negative entries
    cfg = SensorNoiseConfig(read_noise=0.0)
    y = noisy_measurements(torch.cat([lum, torch.zeros(1, 8, dtype=torch.float64)]), W, cfg, torch.Generator().manual_seed(0))
    y.sum().backward()
    assert torch.isfinite(y).all() and torch.isfinite(W.grad).all()
    black = noisy_measurements(torch.zeros(2, 8, dtype=torch.float64), W, cfg, torch.Generator().manual_seed(0))
    assert torch.equal(black, torch.zeros_like(black))


def test_config_validation_names_the_field():
    for bad, fld in ((dict(full_well=0), "full_well"), (dict(read_noise=-1), "read_noise"), (dict(headroom=0.5), "headroom"),
                     (dict(outlier_share=1.5), "outlier_share"), (dict(outlier_kind="pepper"), "outlier_kind"),
                     (dict(outlier_dof=2), "outlier_dof"), (dict(gain_sigma=float("nan")), "gain_sigma")):
        with pytest.raises(FormatError, match=fld):
            SensorNoiseConfig(**bad)
    with pytest.raises(FormatError, match="shot"):
        SensorNoiseConfig.from_dict({"shot": 1})
    with pytest.raises(FormatError, match="sensor_noise.full_well"):
        NetworkConfig(n_leds=16, sensor_noise={"full_well": -3})
    with pytest.raises(FormatError, match="sensor_noise"):
        NetworkConfig(raw_inputs=8, sensor_noise={})


def test_network_config_round_trip_and_default_unchanged():
    plain = NetworkConfig(n_leds=16)
    assert "sensor_noise" not in plain.to_dict()  # older cards and run configs compare equal
    cfg = NetworkConfig(n_leds=16, sensor_noise={"full_well": 1000.0})
    d = json.loads(json.dumps(cfg.to_dict()))
    assert d["sensor_noise"]["full_well"] == 1000.0
    assert NetworkConfig.from_dict(d) == cfg and isinstance(cfg.sensor_noise, SensorNoiseConfig)


def test_pattern_layer_uses_the_physical_noise_only_in_training():
    cfg = SensorNoiseConfig(full_well=200.0)
    layer = PatternLayer(32, 3, sensor_noise=cfg)
    x = torch.rand(10, 32) / 32
    clean = x @ layer.normalized_weight().T
    layer.eval()
    assert torch.equal(layer(x), clean)
    layer.train()
    layer.generator = torch.Generator().manual_seed(4)
    a = layer(x)
    want = noisy_measurements(x, layer.normalized_weight(), cfg, torch.Generator().manual_seed(4))
    assert torch.equal(a, want) and not torch.allclose(a, clean)
    # a FeatureNet passes it to both pattern layers
    net = FeatureNet(NetworkConfig(n_leds=32, sensor_noise=cfg))
    assert net.sensitive_patterns.sensor_noise == cfg and net.insensitive_patterns.sensor_noise == cfg
