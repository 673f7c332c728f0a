"""Which captures ``adapted-features`` reads: the photos must show its pattern layers."""

import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from lumimvs.errors import LumimvsError

sys.path.insert(0, str(Path(__file__).parents[1] / "features"))
from test_learned_patterns import _capture_of, _variant  # noqa: E402


def _adapted(tmp_path, name, base, edit=lambda net: None):
    """``base``'s weights with ``edit`` applied, saved as an adapted model of ``base``."""
    import torch

    from lumimvs.model.model_files import load_model, read_model_card, save_model

    net = load_model(base)
    with torch.no_grad():
        edit(net)
    card = read_model_card(base)
    keep = {k: card[k] for k in ("rig_fingerprint", "rig_name") if k in card}
    save_model(net, tmp_path / name, {**keep, "adaptation": {"base_model": {"weights_sha256": card["weights_sha256"]}}})
    return tmp_path / name


def test_an_adapted_sibling_reads_photos_that_record_its_patterns(tmp_path):
    import lumimvs.adapt  # noqa: F401 (registers adapted-features)
    from lumimvs.features.registry import get_method
    from lumimvs.model.model_files import read_model_card
    from lumimvs.rig import get_preset

    rig = get_preset("lightstage-paper")
    method = get_method("adapted-features")
    photographer = _variant(tmp_path, "a", lambda net: next(net.sensitive_mlp.parameters()).mul_(1.01))
    sibling = _variant(tmp_path, "b", lambda net: next(net.insensitive_post.parameters()).mul_(0.99))
    of_sibling = _adapted(tmp_path, "adapted-b", sibling, lambda net: net.sensitive_mlp[0].bias.add_(0.1))
    moved = _adapted(tmp_path, "adapted-moved", sibling, lambda net: net.sensitive_patterns.weight[0, 0].add_(1e-6))
    cfg = lambda model: SimpleNamespace(model=str(model))  # noqa: E731
    cap = _capture_of(photographer, rig)
    assert method.model_sha(cap, cfg(of_sibling)) == read_model_card(of_sibling)["weights_sha256"]
    with pytest.raises(LumimvsError, match="show the patterns of the model"):
        method.model_sha(cap, cfg(moved))
    old = _capture_of(photographer, rig)  # made before captures recorded the digest: only the base's own photos
    del old.pattern_set("model").meta["patterns_sha256"]
    with pytest.raises(LumimvsError, match="show the patterns of the model"):
        method.model_sha(old, cfg(of_sibling))
    assert method.model_sha(old, cfg(_adapted(tmp_path, "adapted-a", photographer)))
