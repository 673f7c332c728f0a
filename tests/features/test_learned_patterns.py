from pathlib import Path
from types import SimpleNamespace

import pytest

from lumimvs.errors import LumimvsError
from lumimvs.features.methods.learned import same_patterns_as

BASE = "a" * 64


def card(freeze, init_sha):
    return {"weights_sha256": "b" * 64, "train_config": {"freeze_patterns": freeze},
            "init_model": None if init_sha is None else {"weights_sha256": init_sha}}


def test_only_a_frozen_fine_tune_of_the_photographed_model_reads_its_photos():
    assert same_patterns_as(card(True, BASE), BASE)
    assert not same_patterns_as(card(False, BASE), BASE)        # its patterns moved
    assert not same_patterns_as(card(True, "c" * 64), BASE)     # frozen, but from another model
    assert not same_patterns_as(card(True, None), BASE)         # no init model at all
    assert not same_patterns_as({"weights_sha256": "b" * 64}, BASE)  # a card without training records
    # an average of such fine-tunes (lumimvs average-models) lists the models whose patterns it has
    assert same_patterns_as({"weights_sha256": "d" * 64, "same_patterns_as": ["b" * 64, BASE]}, BASE)
    assert not same_patterns_as({"weights_sha256": "d" * 64, "same_patterns_as": ["b" * 64]}, BASE)


def _variant(tmp_path, name, edit):
    """The shipped model with ``edit(net)`` applied, saved as ``tmp_path/name`` (no training record)."""
    import torch

    from lumimvs.model.model_files import load_model, read_model_card, resolve_model_dir, save_model

    net = load_model("default")
    with torch.no_grad():
        edit(net)
    card = read_model_card(resolve_model_dir("default"))
    keep = {k: card[k] for k in ("rig_fingerprint", "rig_name") if k in card}
    save_model(net, tmp_path / name, keep)
    return tmp_path / name


def _capture_of(model, rig):
    """What ``photographed_model_sha`` reads of a capture whose 'model' photos show ``model``'s patterns."""
    from lumimvs.capture.pattern_sets import _model_patterns

    _, meta = _model_patterns(str(model), rig)
    pattern_set = SimpleNamespace(meta=meta)
    return SimpleNamespace(rig=rig, root=Path("cap"), has_set=lambda name: name == "model",
                           pattern_set=lambda name: pattern_set)


def test_a_model_with_the_photographed_patterns_reads_the_photos_sibling_or_not(tmp_path):
    from lumimvs.features.methods.learned import photographed_model_sha
    from lumimvs.model.model_files import load_model, read_model_card, resolve_model_dir
    from lumimvs.rig import get_preset

    rig = get_preset("lightstage-paper")
    sibling_a = _variant(tmp_path, "a", lambda net: next(net.sensitive_mlp.parameters()).mul_(1.01))
    sibling_b = _variant(tmp_path, "b", lambda net: next(net.insensitive_post.parameters()).mul_(0.99))
    moved = _variant(tmp_path, "moved", lambda net: net.sensitive_patterns.weight[0, 0].add_(1e-6))
    cap = _capture_of(sibling_a, rig)
    assert cap.pattern_set("model").meta["patterns_sha256"] == load_model("default").patterns_sha256()
    for model in ("default", sibling_a, sibling_b):  # the parent, the photographing model, a sibling
        assert photographed_model_sha(cap, model) == read_model_card(resolve_model_dir(model))["weights_sha256"]
    with pytest.raises(LumimvsError, match="show the patterns of the model"):
        photographed_model_sha(cap, moved)
    # a capture made before the digest: only the photographing model and its frozen fine-tunes
    old = _capture_of(sibling_a, rig)
    del old.pattern_set("model").meta["patterns_sha256"]
    assert photographed_model_sha(old, sibling_a)
    with pytest.raises(LumimvsError, match="show the patterns of the model"):
        photographed_model_sha(old, sibling_b)
