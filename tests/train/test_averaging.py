"""Weight averaging of fine-tunes (``lumimvs average-models``): the weighted mean, its refusals, its card."""

from __future__ import annotations

import pytest
import torch

from lumimvs.cli import main
from lumimvs.errors import LumimvsError
from lumimvs.model import load_model, save_model
from lumimvs.model.model_files import training_config
from lumimvs.model.network import FeatureNet, NetworkConfig, view_spec_from_angle
from lumimvs.train.averaging import average_models, average_state_dicts, pattern_twins_of

LITE = "lightstage-lite"
SMALL = dict(n_leds=12, sensitive_widths=(8, 8), insensitive_pre_widths=(8, 4), insensitive_post_widths=(8,),
             d_sensitive=4, d_insensitive=4)


def _net(seed, **kw):
    torch.manual_seed(seed)
    net = FeatureNet(NetworkConfig(**{**SMALL, **kw})).eval()
    net.card = {"config": net.config.to_dict(), "rig_name": "r", "rig_fingerprint": "f"}
    return net


def _finetune_of(net, seed, scale=0.05):
    """``net`` with every weight but the patterns moved by a few percent (what a fine-tune with frozen
    patterns does)."""
    other = FeatureNet(net.config).eval()
    other.load_state_dict(net.state_dict())
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in other.named_parameters():
            if not name.endswith("_patterns.weight"):
                p.add_(scale * torch.randn(p.shape, generator=g) * p.abs().mean())
    other.card = dict(net.card)
    return other


def test_the_weighted_mean_entry_by_entry():
    g = torch.Generator().manual_seed(1)
    a = {"w": torch.randn(3, 4, generator=g), "b": torch.randn(4, generator=g)}
    b = {"w": torch.randn(3, 4, generator=g), "b": torch.randn(4, generator=g)}
    out = average_state_dicts([a, b], [1.0, 3.0])
    for key in a:
        assert out[key].dtype == torch.float32
        assert torch.allclose(out[key], (0.25 * a[key].double() + 0.75 * b[key].double()).float(), atol=0, rtol=0)
    scaled = average_state_dicts([a, b], [2.0, 6.0])  # the weights are normalised
    assert all(torch.equal(scaled[k], out[k]) for k in a)
    assert all(torch.equal(average_state_dicts([a, b], [1.0, 0.0])[k], a[k]) for k in a)


@pytest.mark.parametrize("states, weights, match", [
    ([], [], "no models"),
    ([{"w": torch.ones(2)}] * 2, [1.0], "1 weights for 2 models"),
    ([{"w": torch.ones(2)}] * 2, [1.0, -1.0], "non-negative"),
    ([{"w": torch.ones(2)}] * 2, [0.0, 0.0], "not all zero"),
    ([{"w": torch.ones(2)}, {"v": torch.ones(2)}], [1.0, 1.0], "other weights"),
    ([{"w": torch.ones(2)}, {"w": torch.ones(3)}], [1.0, 1.0], "shape"),
])
def test_bad_averages_are_refused(states, weights, match):
    with pytest.raises(ValueError, match=match):
        average_state_dicts(states, weights)


def test_averaged_network_is_the_mean_of_the_weights_and_keeps_the_patterns():
    base = _net(3)
    ft1, ft2 = _finetune_of(base, 1), _finetune_of(base, 2)
    soup = average_models([ft1, ft2], [1.0, 1.0], ["a", "b"])
    for key, value in soup.state_dict().items():
        want = (ft1.state_dict()[key].double() + ft2.state_dict()[key].double()) / 2
        assert torch.allclose(value.double(), want, atol=1e-7)
    assert torch.equal(soup.sensitive_patterns.weight, base.sensitive_patterns.weight)
    # weight (1, 0) gives back the first network's features exactly
    lum = torch.rand(6, 12, generator=torch.Generator().manual_seed(0))
    spec = view_spec_from_angle(torch.linspace(0, 6, 6))
    with torch.no_grad():
        assert torch.equal(average_models([ft1, ft2], [1.0, 0.0], ["a", "b"])(lum, spec), ft1(lum, spec))
        mid = soup(lum, spec)
        assert not torch.allclose(mid, ft1(lum, spec)) and not torch.allclose(mid, ft2(lum, spec))


def test_models_that_read_other_photos_or_rigs_are_refused():
    base = _net(3)
    other_patterns = _finetune_of(base, 1)
    with torch.no_grad():
        other_patterns.insensitive_patterns.weight.mul_(1.01)
    with pytest.raises(LumimvsError, match=r"b/model.pt: its lighting patterns \(insensitive_patterns.weight\)"):
        average_models([base, other_patterns], [1.0, 1.0], ["a", "b"])
    other_rig = _finetune_of(base, 1)
    other_rig.card = {**base.card, "rig_fingerprint": "g"}
    with pytest.raises(LumimvsError, match="b/model.json: rig_fingerprint differs"):
        average_models([base, other_rig], [1.0, 1.0], ["a", "b"])
    with pytest.raises(LumimvsError, match="config differs"):
        average_models([base, _net(3, d_sensitive=2)], [1.0, 1.0], ["a", "b"])


@pytest.fixture(scope="module")
def two_finetunes(tmp_path_factory):
    """A trained lite model and a copy with its weights (not its patterns) moved, as model folders."""
    root = tmp_path_factory.mktemp("avg")
    assert main(["train", "--rig", LITE, "--out", str(root / "run"), "--steps-sensitive", "2", "--steps-insensitive", "2",
                 "--steps-joint", "2", "--eval-batches", "2", "--threads", "2", "--device", "cpu", "--quiet"]) == 0
    a = load_model(root / "run" / "model")
    b = _finetune_of(a, 5)
    card = {k: v for k, v in a.card.items() if k not in ("format", "version", "config", "n_patterns", "weights",
                                                          "weights_sha256")}
    save_model(b, root / "b", card)
    return root / "run" / "model", root / "b"


def test_pattern_twins_follow_frozen_fine_tunes_and_averages():
    base, ft = _net(3), _net(3)
    base.card = {**base.card, "weights_sha256": "a"}
    ft.card = {**ft.card, "weights_sha256": "b", "train_config": {"freeze_patterns": True},
               "init_model": {"weights_sha256": "a"}}
    moved = _net(3)
    moved.card = {**ft.card, "weights_sha256": "c", "train_config": {"freeze_patterns": False}}
    soup = _net(3)
    soup.card = {**soup.card, "weights_sha256": "d", "same_patterns_as": ["b", "e"]}
    assert pattern_twins_of([ft, base]) == ["b", "a"]
    assert pattern_twins_of([moved]) == ["c"]          # its start model's patterns were trained on
    assert pattern_twins_of([soup, ft]) == ["d", "b", "e", "a"]
    # a frozen fine-tune of the soup inherits what the soup's patterns read (init_record records it)
    ft_of_soup = _net(3)
    ft_of_soup.card = {**ft_of_soup.card, "weights_sha256": "f", "train_config": {"freeze_patterns": True},
                       "init_model": {"weights_sha256": "d", "pattern_twins": ["b", "e"]}}
    assert pattern_twins_of([ft_of_soup]) == ["f", "d", "b", "e"]
    moved_from_soup = _net(3)
    moved_from_soup.card = {**ft_of_soup.card, "train_config": {"freeze_patterns": False}}
    assert pattern_twins_of([moved_from_soup]) == ["f"]


def test_a_fine_tune_of_an_average_records_what_its_patterns_read(two_finetunes, tmp_path):
    """``init_record`` keeps the start model's pattern twins, so a frozen fine-tune of an average reads
    the photos its members took (as the shipped model 4's fine-tunes read model 3's captures)."""
    from lumimvs.features.methods.learned import same_patterns_as
    from lumimvs.model.network import NetworkConfig
    from lumimvs.train.finetune import init_record

    a_dir, b_dir = two_finetunes
    assert main(["average-models", str(a_dir), str(b_dir), "--out", str(tmp_path / "soup"), "--batches", "0"]) == 0
    soup = load_model(tmp_path / "soup")
    record = init_record(str(tmp_path / "soup"), NetworkConfig.from_dict(soup.card["config"]))
    a = load_model(a_dir)
    assert record["pattern_twins"] == soup.card["same_patterns_as"]
    card = {"train_config": {"freeze_patterns": True}, "init_model": record}
    assert same_patterns_as(card, a.card["weights_sha256"])  # the member's photos
    assert not same_patterns_as({**card, "train_config": {"freeze_patterns": False}}, a.card["weights_sha256"])
    assert "pattern_twins" not in init_record(str(a_dir), NetworkConfig.from_dict(a.card["config"]))


def test_average_models_command(two_finetunes, tmp_path, capsys):
    a_dir, b_dir = two_finetunes
    out = tmp_path / "soup"
    assert main(["average-models", str(a_dir), str(b_dir), "--weight", "1", "--weight", "3", "--out", str(out),
                 "--batches", "2"]) == 0
    assert "mean of 2 models, held-out L_main" in capsys.readouterr().out
    soup, a, b = load_model(out), load_model(a_dir), load_model(b_dir)
    card = soup.card
    assert [e["weight"] for e in card["average_of"]] == [0.25, 0.75]
    assert [e["weights_sha256"] for e in card["average_of"]] == [a.card["weights_sha256"], b.card["weights_sha256"]]
    assert card["rig_name"] == LITE and card["heldout_loss"]["batches"] == 2
    assert card["same_patterns_as"] == [a.card["weights_sha256"], b.card["weights_sha256"]]
    for key, value in soup.state_dict().items():
        assert torch.allclose(value, 0.25 * a.state_dict()[key] + 0.75 * b.state_dict()[key], atol=1e-6)

    before = (out / "model.pt").read_bytes()
    assert main(["average-models", str(a_dir), str(b_dir), "--out", str(out), "--batches", "0"]) == 2  # exists
    assert "--overwrite" in capsys.readouterr().err and (out / "model.pt").read_bytes() == before
    assert main(["average-models", str(a_dir), str(b_dir), "--out", str(out), "--batches", "0", "--overwrite"]) == 0
    assert "heldout_loss" not in load_model(out).card
    # an average of averages keeps every model's provenance, a level down
    assert main(["average-models", str(a_dir), str(out), "--out", str(tmp_path / "wise"), "--batches", "0"]) == 0
    inner = load_model(tmp_path / "wise").card["average_of"]
    assert inner[0]["train_config"] == a.card["train_config"]
    assert [e["weights_sha256"] for e in inner[1]["average_of"]] == [a.card["weights_sha256"], b.card["weights_sha256"]]
    # whose generator settings adaptation uses: the heaviest model's, through the nested averages
    assert training_config(load_model(tmp_path / "wise").card) == a.card["train_config"]
    b_card = dict(b.card)
    b_card["train_config"] = {**a.card["train_config"], "metal_share": 0.5}
    assert training_config({"average_of": [{"weight": 0.4, **a.card}, {"weight": 0.6, **b_card}]})["metal_share"] == 0.5
    assert training_config({"config": {}}) == {}
    assert main(["average-models", str(a_dir), "--out", str(tmp_path / "x")]) == 2
    assert main(["average-models", str(a_dir), str(b_dir), "--weight", "1", "--out", str(tmp_path / "x")]) == 2
    assert "1 --weight for 2 models" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
