"""The inference-only fast path (``lumimvs.model.inference``) computes the plain forward's features."""

import pytest
import torch

from lumimvs.model.inference import FeatureInference
from lumimvs.model.network import FeatureNet, NetworkConfig, view_spec_from_angle

SMALL = dict(sensitive_widths=(8, 8, 6), insensitive_pre_widths=(8, 4), insensitive_post_widths=(8, 5),
             d_sensitive=4, d_insensitive=3)


def scrambled(cfg: NetworkConfig, dtype=torch.float32, seed=0) -> FeatureNet:
    """A network whose every parameter is random: freshly built ones have zero biases and an
    identity combine, which would hide a dropped bias or a mixed-up combine block."""
    net = FeatureNet(cfg).to(dtype).eval()
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(p + 0.3 * torch.randn(p.shape, generator=g, dtype=dtype) * max(p.std().item() if p.numel() > 1 else 0, 0.1))
    return net


def inputs(net: FeatureNet, n: int, dtype=torch.float32, seed=1):
    g = torch.Generator().manual_seed(seed)
    # measurements of the scale a real capture gives (a unit pattern on the paper rig: ~1/sqrt(L))
    scale = 1.0 if net.config.raw_mode else net.config.n_leds ** -0.5
    meas = torch.rand(n, net.config.n_measurements, generator=g, dtype=dtype) * scale
    view = view_spec_from_angle(torch.rand(n, generator=g, dtype=dtype) * 6.283)
    return meas, view


def plain(net, meas, view, branch=None):
    with torch.inference_mode():
        return net.features_from_measurements(*net.split_measurements(meas), view, branch)


@pytest.mark.parametrize("kw", [
    dict(n_leds=12),
    dict(n_leds=12, input_scale=7.5),
    dict(n_leds=12, branch="sensitive", m_insensitive=0),
    dict(n_leds=12, branch="insensitive", m_sensitive=0, m_insensitive=4),
    dict(raw_inputs=6),
])
@pytest.mark.parametrize("branch", [None, "sensitive", "insensitive"])
def test_equals_plain_forward_float64(kw, branch):
    net = scrambled(NetworkConfig(**SMALL, **kw), torch.float64)
    if net.config.branch != "both" and branch not in (None, net.config.branch):
        pytest.skip("a single-branch model has one output")
    meas, view = inputs(net, 37, torch.float64)
    # a chunk size that does not divide the rows: the short last chunk uses its own buffers
    fast = FeatureInference(net, batch=10, branch=branch)
    want = plain(net, meas, view, branch)
    got = fast.features(meas, view)
    assert got.shape == want.shape
    assert torch.allclose(got, want, rtol=0, atol=1e-12)
    # one view specification for all rows (one image): folded into the first layers' biases
    assert torch.allclose(fast.features(meas, view[3]), plain(net, meas, view[3], branch), rtol=0, atol=1e-12)
    # the same evaluator with per-row views again: the fold must not stick
    assert torch.allclose(fast.features(meas, view), want, rtol=0, atol=1e-12)


def test_paper_size_network_float32_within_1e5():
    net = scrambled(NetworkConfig(n_leds=24576), seed=3)
    meas, view = inputs(net, 1500)
    want = plain(net, meas, view)
    got = net.fast_features(meas, view)
    assert (got - want).abs().max().item() < 1e-5
    assert torch.allclose(got.norm(dim=1), want.norm(dim=1), atol=1e-5)


def test_black_pixels_give_what_the_plain_forward_gives():
    # all-zero measurements: the insensitive branch's normalisation must not make NaNs
    net = scrambled(NetworkConfig(n_leds=12, **SMALL))
    meas = torch.zeros(5, net.config.n_measurements)
    view = view_spec_from_angle(torch.zeros(5))
    got = net.fast_features(meas, view)
    assert torch.isfinite(got).all()
    assert torch.allclose(got, plain(net, meas, view), atol=1e-6)


def test_fast_features_uses_the_current_weights():
    net = scrambled(NetworkConfig(n_leds=12, **SMALL))
    meas, view = inputs(net, 9)
    before = net.fast_features(meas, view)
    with torch.no_grad():
        net.combine.weight.mul_(2.0)
    after = net.fast_features(meas, view)
    assert torch.allclose(after, 2 * before, atol=1e-6)
    assert torch.allclose(after, plain(net, meas, view), atol=1e-6)


def test_out_argument_and_errors():
    net = scrambled(NetworkConfig(n_leds=12, **SMALL))
    meas, view = inputs(net, 11)
    fast = FeatureInference(net, batch=4)
    out = torch.full((11, 7), float("nan"))
    res = fast.features(meas, view, out=out)
    assert res is out and torch.allclose(out, plain(net, meas, view), atol=1e-6)
    assert not res.requires_grad
    with pytest.raises(ValueError):
        fast.features(meas, view, out=torch.empty(11, 6))
    with pytest.raises(ValueError):
        fast.features(meas[:, :3], view)
    with pytest.raises(ValueError):
        fast.features(meas, view[:, :1])
    with pytest.raises(ValueError):
        FeatureInference(net, batch=0)


def test_worker_threads_give_the_same_features_and_restore_the_thread_count():
    net = scrambled(NetworkConfig(n_leds=12, **SMALL))
    meas, view = inputs(net, 53)
    want = plain(net, meas, view)
    before = torch.get_num_threads()
    for workers in (2, 3):  # chunks of 5 rows handed out to the workers in turn
        fast = FeatureInference(net, batch=5, workers=workers)
        assert torch.allclose(fast.features(meas, view), want, atol=1e-6)
        assert torch.allclose(fast.features(meas, view[0]), plain(net, meas, view[0]), atol=1e-6)
        assert torch.get_num_threads() == before
    with pytest.raises(ValueError):
        FeatureInference(net, workers=0)
