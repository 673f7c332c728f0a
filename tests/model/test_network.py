"""The two-branch network, its configuration, and the model folder (save / load)."""

import json
import types

import pytest
import torch
from torch import nn

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.model.loss import total_loss
from lumimvs.model.network import (
    FeatureNet,
    NetworkConfig,
    RigMismatchError,
    load_model,
    read_model_card,
    save_model,
    view_spec_from_angle,
)

SMALL = dict(sensitive_widths=(8, 8), insensitive_pre_widths=(8, 4), insensitive_post_widths=(8,),
             d_sensitive=4, d_insensitive=4)


def small_net(**kw):
    return FeatureNet(NetworkConfig(**{"n_leds": 12, **SMALL, **kw}))


def batch(n, n_leds=12, dtype=torch.float32):
    g = torch.Generator().manual_seed(n)
    return torch.rand(n, n_leds, generator=g, dtype=dtype), view_spec_from_angle(torch.rand(n, generator=g, dtype=dtype) * 6.28)


def _linears(seq):
    return [m for m in seq if isinstance(m, nn.Linear)]


def test_default_architecture_is_the_papers():
    net = FeatureNet(NetworkConfig(n_leds=96))
    s = _linears(net.sensitive_mlp)
    assert len(s) == 9
    assert [l.in_features for l in s] == [3 + 2, 128, 256, 512, 1024, 1024, 512, 256, 64]
    assert s[-1].out_features == 8
    # LeakyReLU(0.2) between fc layers, none after the last
    acts = [m for m in net.sensitive_mlp if isinstance(m, nn.LeakyReLU)]
    assert len(acts) == 8 and all(a.negative_slope == 0.2 for a in acts)
    assert isinstance(net.sensitive_mlp[-1], nn.Linear)
    pre, post = _linears(net.insensitive_pre), _linears(net.insensitive_post)
    assert [l.out_features for l in pre] == [128, 256, 128, 64, 8] and pre[0].in_features == 5
    assert [l.in_features for l in post] == [8 + 2, 256, 512, 512, 256, 128] and post[-1].out_features == 8
    assert net.combine.bias is None and torch.equal(net.combine.weight, torch.eye(16))
    assert net.sensitive_patterns.weight.shape == (3, 96) and net.insensitive_patterns.weight.shape == (5, 96)
    assert net.pattern_matrix().shape == (8, 96)
    x, v = batch(4, 96)
    assert net(x, v).shape == (4, 16)


def test_branch_codes_are_unit_and_combine_starts_as_concatenation():
    net = small_net().eval()
    x, v = batch(6)
    hs, hi = net(x, v, branch="sensitive"), net(x, v, branch="insensitive")
    assert torch.allclose(hs.norm(dim=1), torch.ones(6), atol=1e-6)
    assert torch.allclose(hi.norm(dim=1), torch.ones(6), atol=1e-6)
    assert torch.allclose(net(x, v), torch.cat([hs, hi], dim=1), atol=1e-6)


def test_forward_is_measure_then_features():
    net = small_net().eval()
    x, v = batch(5)
    ms, mi = net.measure(x)
    assert ms.shape == (5, 3) and mi.shape == (5, 5)
    assert torch.allclose(torch.cat([ms, mi], dim=1), x @ net.pattern_matrix().T, atol=1e-6)
    assert torch.equal(net.features_from_measurements(ms, mi, v), net(x, v))
    s, i = net.split_measurements(torch.cat([ms, mi], dim=1))
    assert torch.equal(s, ms) and torch.equal(i, mi)


def test_insensitive_branch_ignores_intensity_sensitive_does_not():
    net = small_net().eval()
    x, v = batch(5)
    assert torch.allclose(net(3.7 * x, v, branch="insensitive"), net(x, v, branch="insensitive"), atol=1e-6)
    assert not torch.allclose(net(3.7 * x, v, branch="sensitive"), net(x, v, branch="sensitive"), atol=1e-3)
    assert torch.isfinite(net(torch.zeros(2, 12), v[:2])).all()  # a black pixel gives no NaN


def test_view_spec_broadcasts():
    net = small_net().eval()
    x, _ = batch(7)
    v = view_spec_from_angle(torch.tensor(0.3))
    assert v.shape == (2,)
    assert torch.allclose(net(x, v), net(x, v.expand(7, 2)))
    assert torch.allclose(net(x.reshape(7, 1, 12), v), net(x, v).reshape(7, 1, 8))
    with pytest.raises(ValueError):
        net(x, torch.zeros(7, 3))


def test_view_spec_matters():
    net = small_net().eval()
    x, v = batch(5)
    assert not torch.allclose(net(x, v), net(x, -v), atol=1e-4)


def test_gradients_reach_the_pattern_weights():
    net = small_net().train()
    x1, v1 = batch(25)
    x2, v2 = batch(26)
    loss = total_loss(net(x1, v1), net(x2[:25], v2[:25]), net.combine_weight, lam=3.0)
    loss.backward()
    for layer in (net.sensitive_patterns, net.insensitive_patterns):
        assert layer.weight.grad is not None and torch.isfinite(layer.weight.grad).all()
        assert layer.weight.grad.abs().max() > 0
    assert net.combine.weight.grad.abs().max() > 0


def test_gradcheck_float64():
    net = small_net().double().eval()  # eval: the training noise is random, gradcheck needs a function
    x, v = batch(3, dtype=torch.float64)
    names = ["sensitive_patterns.weight", "insensitive_patterns.weight", "combine.weight",
             "sensitive_mlp.0.weight", "insensitive_post.0.bias"]
    params = {k: p.detach().clone().requires_grad_(True) for k, p in net.named_parameters() if k in names}
    assert len(params) == len(names)

    def f(x, v, *ps):
        return torch.func.functional_call(net, dict(zip(names, ps)), (x, v))

    x.requires_grad_(True)
    v.requires_grad_(True)
    assert torch.autograd.gradcheck(f, (x, v, *[params[k] for k in names]))


def test_training_noise_and_generator():
    cfg = NetworkConfig(n_leds=12, noise_sigma=0.01, **SMALL)
    x, v = batch(4)
    a, b = FeatureNet(cfg), FeatureNet(cfg)
    b.load_state_dict(a.state_dict())
    a.eval()
    b.eval()
    assert torch.equal(a(x, v), b(x, v))
    a.train().set_generator(torch.Generator().manual_seed(5))
    b.train().set_generator(torch.Generator().manual_seed(5))
    ya, yb = a(x, v), b(x, v)
    assert torch.equal(ya, yb)
    a.eval()
    assert not torch.allclose(ya, a(x, v))


def test_raw_input_mode():
    net = FeatureNet(NetworkConfig(raw_inputs=6, **SMALL))
    assert net.sensitive_patterns is None and net.insensitive_patterns is None
    x, v = batch(5, n_leds=6)
    net.train()
    ms, mi = net.measure(x)
    assert ms is mi and ms.shape == (5, 6) and not torch.equal(ms, x)  # one noisy measurement for both
    net.eval()
    ms, mi = net.measure(x)
    assert torch.equal(ms, x)
    assert net(x, v).shape == (5, 8)
    with pytest.raises(LumimvsError):
        net.pattern_matrix()


def test_single_branch_models():
    net = small_net(branch="sensitive", m_insensitive=0)
    assert net.combine is None and net.insensitive_pre is None and net.combine_weight is None
    x, v = batch(3)
    assert net(x, v).shape == (3, 4)
    with pytest.raises(ValueError):
        net(x, v, branch="both")
    net = small_net(branch="insensitive", m_sensitive=0, m_insensitive=4)
    assert net(x, v).shape == (3, 4) and net.pattern_matrix().shape == (4, 12)


@pytest.mark.parametrize("kw, field", [
    (dict(), "n_leds"),
    (dict(n_leds=12, raw_inputs=6), "n_leds"),
    (dict(n_leds=12, branch="sensitive"), "m_insensitive"),
    (dict(n_leds=12, m_sensitive=0), "m_sensitive"),
    (dict(n_leds=12, d_sensitive=0), "d_sensitive"),
    (dict(n_leds=12, branch="left"), "branch"),
    (dict(n_leds=12, sensitive_widths=(8, -1)), "sensitive_widths"),
])
def test_config_validation(kw, field):
    with pytest.raises(FormatError) as e:
        NetworkConfig(**kw)
    assert e.value.field == field


def test_config_round_trip_through_json():
    cfg = NetworkConfig(n_leds=12, m_sensitive=5, m_insensitive=3, **SMALL)
    back = NetworkConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg
    with pytest.raises(FormatError):
        NetworkConfig.from_dict({**cfg.to_dict(), "depth": 3})


# ----------------------------------------------------------------------------- save / load
@pytest.fixture
def trained(tmp_path):
    torch.manual_seed(0)
    net = small_net()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.1 * torch.randn_like(p))  # not the initial state
    card = {"rig_fingerprint": "abc123", "rig_name": "test-rig", "steps": 17, "heldout_loss": 42.5}
    save_model(net, tmp_path / "model", card)
    return net, tmp_path / "model"


def test_save_load_round_trip(trained):
    net, d = trained
    loaded = load_model(d)
    assert not loaded.training and loaded.config == net.config
    x, v = batch(9)
    net.eval()
    assert torch.equal(loaded(x, v), net(x, v))
    card = read_model_card(d)
    assert card["steps"] == 17 and card["rig_name"] == "test-rig" and card["format"] == "lumimvs.model"
    assert card["config"]["n_leds"] == 12 and "created" in card and loaded.card == card


def test_save_refuses_existing(trained):
    net, d = trained
    with pytest.raises(LumimvsError, match="exists"):
        save_model(net, d, {})
    save_model(net, d, {}, overwrite=True)


def test_truncated_weights_are_refused(trained):
    _, d = trained
    pt = d / "model.pt"
    pt.write_bytes(pt.read_bytes()[:-100])
    with pytest.raises(LumimvsError, match="model.pt"):
        load_model(d)
    pt.write_bytes(b"garbage")
    with pytest.raises(LumimvsError, match="model.pt"):
        load_model(d)


def test_weights_of_another_shape_are_refused(trained, tmp_path):
    _, d = trained
    other = tmp_path / "other"
    save_model(small_net(d_sensitive=5), other, {})
    (d / "model.pt").write_bytes((other / "model.pt").read_bytes())
    card = json.loads((d / "model.json").read_text())
    with pytest.raises(LumimvsError, match="checksum"):
        load_model(d)
    card["weights_sha256"] = load_model(other).card["weights_sha256"]  # a card edited to match: the shapes tell
    (d / "model.json").write_text(json.dumps(card))
    with pytest.raises(LumimvsError, match="model.pt.*configuration"):
        load_model(d)


def test_a_card_without_its_checksum_is_refused(trained, tmp_path):
    """Without ``weights_sha256`` a swapped model.pt of the same shapes would load as if it were the model."""
    net, d = trained
    swapped = tmp_path / "swapped"
    torch.manual_seed(5)
    save_model(small_net(), swapped, {})                      # same architecture, other weights
    (d / "model.pt").write_bytes((swapped / "model.pt").read_bytes())
    card = json.loads((d / "model.json").read_text())
    del card["weights_sha256"]
    (d / "model.json").write_text(json.dumps(card))
    with pytest.raises(LumimvsError, match=r"model.json: field 'weights_sha256': missing"):
        load_model(d)
    card["weights_sha256"] = None
    (d / "model.json").write_text(json.dumps(card))
    with pytest.raises(LumimvsError, match="weights_sha256"):
        load_model(d)


def test_the_same_weights_are_the_same_bytes(trained, tmp_path):
    """torch.save to a path names the archive's inner folder after the (random) temporary file: the
    checksum must depend on the weights only."""
    net, d = trained
    save_model(net, tmp_path / "a", {})
    save_model(net, tmp_path / "b" / "elsewhere", {})
    a, b = (tmp_path / "a" / "model.pt").read_bytes(), (tmp_path / "b" / "elsewhere" / "model.pt").read_bytes()
    assert a == b == (d / "model.pt").read_bytes()
    assert read_model_card(tmp_path / "a")["weights_sha256"] == read_model_card(d)["weights_sha256"]
    assert torch.equal(load_model(tmp_path / "a")(*batch(3)), load_model(d)(*batch(3)))


def test_the_shipped_model_has_its_checksum():
    import hashlib

    from lumimvs.model.network import DEFAULT_MODEL_DIR

    card = read_model_card(DEFAULT_MODEL_DIR)
    assert card["weights_sha256"] == hashlib.sha256((DEFAULT_MODEL_DIR / "model.pt").read_bytes()).hexdigest()
    load_model("default")


def test_missing_files(trained):
    _, d = trained
    (d / "model.pt").unlink()
    with pytest.raises(LumimvsError, match="model.pt"):
        load_model(d)
    (d / "model.json").unlink()
    with pytest.raises(LumimvsError, match="model.json"):
        load_model(d)
    (d / "model.json").write_text("{")
    with pytest.raises(LumimvsError, match="model.json"):
        load_model(d)


def test_rig_mismatch(trained):
    _, d = trained
    same = types.SimpleNamespace(fingerprint=lambda: "abc123", name="test-rig", n_leds=12)
    other = types.SimpleNamespace(fingerprint=lambda: "fff000", name="other-rig", n_leds=12)
    load_model(d, rig=same)
    with pytest.raises(RigMismatchError, match="model.json"):
        load_model(d, rig=other)
    wrong_leds = types.SimpleNamespace(fingerprint=lambda: "abc123", name="test-rig", n_leds=96)
    with pytest.raises(RigMismatchError):
        load_model(d, rig=wrong_leds)


def test_real_rig_fingerprint(tmp_path):
    from lumimvs.rig.rig import get_preset

    rig = get_preset("lightstage-lite")
    net = FeatureNet(NetworkConfig(n_leds=rig.n_leds, **SMALL))
    save_model(net, tmp_path, {"rig_fingerprint": rig.fingerprint(), "rig_name": rig.name})
    load_model(tmp_path, rig=rig)
    other = get_preset("lightstage-lite")
    other.leds.intensities *= 1.5  # recalibrated LEDs: another rig for the model
    assert other.fingerprint() != rig.fingerprint()
    with pytest.raises(RigMismatchError, match="fingerprint"):
        load_model(tmp_path, rig=other)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_device_follows_inputs_and_loads_on_cpu(tmp_path):
    net = small_net().to("cuda").train()
    net.set_generator(torch.Generator().manual_seed(0))  # a CPU generator also drives GPU noise
    x, v = batch(4)
    assert net(x.cuda(), v.cuda()).device.type == "cuda"
    net.eval()
    save_model(net, tmp_path, {})
    loaded = load_model(tmp_path)
    assert next(loaded.parameters()).device.type == "cpu"
    assert torch.allclose(loaded(x, v), net(x.cuda(), v.cuda()).cpu(), atol=1e-5)


def test_resolve_model_dir(tmp_path):
    from lumimvs.errors import LumimvsError
    from lumimvs.model.network import DEFAULT_MODEL_DIR, resolve_model_dir

    (tmp_path / "run" / "model").mkdir(parents=True)
    (tmp_path / "run" / "model" / "model.json").write_text("{}")
    assert resolve_model_dir(tmp_path / "run") == tmp_path / "run" / "model"   # a training run folder
    assert resolve_model_dir(tmp_path / "x") == tmp_path / "x"
    if (DEFAULT_MODEL_DIR / "model.json").exists():
        assert resolve_model_dir(None) == resolve_model_dir("default") == DEFAULT_MODEL_DIR
    else:
        with pytest.raises(LumimvsError, match="no default model"):
            resolve_model_dir("default")
