"""Weight averaging of fine-tunes of one model ("model soup"; with the start model among them,
the interpolation of a fine-tune back towards it).

Fine-tunes that start from one model with frozen patterns differ by a few percent of each weight
and share the lighting patterns exactly, so their weighted mean is a model that reads the same
photos. Two uses: averaging seeds of one recipe (against the spread of single runs), and mixing
the start model back in (to keep part of what a fine-tune forgets). What each gave is in
``docs/results.md``, "Averaging fine-tunes, and a fine-tune that moves the patterns".

Models whose patterns differ are refused: the mean of two sets of patterns photographs a capture
neither model's photos are of.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from lumimvs.errors import LumimvsError
from lumimvs.io.files import check_writable
from lumimvs.model.feature_net import FeatureNet
from lumimvs.model.model_files import CARD_FILE, WEIGHTS_FILE, pattern_twins, save_model
from lumimvs.train.evaluate import DEFAULT_BATCHES, evaluate_model

#: Card entries naming the rig, which the average keeps.
RIG_CARD_KEYS = ("rig_fingerprint", "rig_name", "rig_spec")
#: Card entries that every averaged model must share (its network and rig).
SHARED_CARD_KEYS = ("config", *RIG_CARD_KEYS)
#: Card entries that say how a model was made, kept in ``average_of`` for each averaged model (so the
#: card of an average of averages still names every training run and its settings).
PROVENANCE_KEYS = ("train_config", "init_model", "snapshot_of", "trained", "average_of")
#: State-dict entries of the lighting patterns (equal in all models, kept as they are).
PATTERN_SUFFIX = "_patterns.weight"


def average_state_dicts(states: Sequence[dict[str, torch.Tensor]], weights: Sequence[float]) -> dict[str, torch.Tensor]:
    """``sum_i w_i * state_i`` per entry, in float64 then cast back, with ``w`` normalised to sum 1.

    Args:
        states: state dicts with the same keys and shapes.
        weights: one non-negative weight per state, not all zero.

    Raises:
        ValueError: no states, a weight count that differs, a negative or all-zero weight, keys or
            shapes that differ.
    """
    if not states:
        raise ValueError("no models to average")
    if len(weights) != len(states):
        raise ValueError(f"{len(weights)} weights for {len(states)} models")
    if any(w < 0 for w in weights) or sum(weights) <= 0:
        raise ValueError(f"weights must be non-negative and not all zero, got {list(weights)}")
    total = float(sum(weights))
    keys = list(states[0])
    out = {}
    for i, s in enumerate(states[1:], 1):
        if list(s) != keys:
            raise ValueError(f"model {i + 1} has other weights than model 1: {sorted(set(s) ^ set(keys))}")
    for key in keys:
        ref = states[0][key]
        acc = torch.zeros(ref.shape, dtype=torch.float64)
        for i, (s, w) in enumerate(zip(states, weights)):
            if s[key].shape != ref.shape:
                raise ValueError(f"{key}: shape {tuple(s[key].shape)} in model {i + 1}, {tuple(ref.shape)} in model 1")
            acc += (w / total) * s[key].to(torch.float64)
        out[key] = acc.to(ref.dtype)
    return out


def average_models(nets: Sequence[FeatureNet], weights: Sequence[float], names: Sequence[str]) -> FeatureNet:
    """The weighted mean of ``nets`` (loaded by ``lumimvs.model.load_model``, each with its ``card``) as
    a new ``FeatureNet`` in evaluation mode.

    Raises:
        LumimvsError naming the model: another network configuration or rig than the first's, or other
        lighting patterns (which would photograph a capture no model's photos are of).
    """
    first = nets[0]
    for net, name in zip(nets[1:], names[1:]):
        for key in SHARED_CARD_KEYS:
            if net.card.get(key) != first.card.get(key):
                raise LumimvsError(f"{name}/{CARD_FILE}: {key} differs from {names[0]}'s; only fine-tunes of "
                                   "one model can be averaged")
        a, b = first.state_dict(), net.state_dict()
        for key in a:
            if key.endswith(PATTERN_SUFFIX) and not torch.equal(a[key], b[key]):
                raise LumimvsError(f"{name}/{WEIGHTS_FILE}: its lighting patterns ({key}) differ from {names[0]}'s; "
                                   "averaged models must read the same photos (fine-tune with --freeze-patterns)")
    try:
        state = average_state_dicts([n.state_dict() for n in nets], weights)
    except ValueError as e:
        raise LumimvsError(str(e)) from None
    out = FeatureNet(first.config)
    out.load_state_dict(state, strict=True)
    out.eval()
    return out


def pattern_twins_of(nets: Sequence[FeatureNet]) -> list[str]:
    """Weights checksums of the models known to have the patterns of ``nets`` (checked equal by
    ``average_models``): each model's own and its ``lumimvs.model.model_files.pattern_twins``. The
    card keeps them as ``same_patterns_as`` so that captures which record only the weights of the
    model that photographed them (``lumimvs.features.methods.learned``) are read by the average."""
    shas = [sha for n in nets for sha in (n.card.get("weights_sha256"), *pattern_twins(n.card))]
    return [sha for sha in dict.fromkeys(shas) if isinstance(sha, str)]


def write_average(nets: Sequence[FeatureNet], weights: Sequence[float], names: Sequence[str], out_dir: str | Path,
                  rig=None, heldout_batches: int = DEFAULT_BATCHES, overwrite: bool = False) -> Path:
    """Average ``nets`` (``average_models``) and save the result in ``out_dir``, with a card naming every
    model, its checksum and its weight (``average_of``) and the held-out ``L_main`` on ``rig`` over
    ``heldout_batches`` batches (0 or no rig: none). Each ``average_of`` entry keeps the model's own
    ``PROVENANCE_KEYS``. Returns the path of ``model.json``; nothing is
    written if a check fails."""
    out_dir = Path(out_dir)
    check_writable(out_dir / CARD_FILE, overwrite)
    check_writable(out_dir / WEIGHTS_FILE, overwrite)
    net = average_models(nets, weights, names)
    total = float(sum(weights))
    card: dict[str, Any] = {key: nets[0].card[key] for key in RIG_CARD_KEYS if key in nets[0].card}
    card["average_of"] = [{"model": str(name), "weight": w / total, "weights_sha256": n.card.get("weights_sha256"),
                           "steps": n.card.get("steps"), "heldout_loss": n.card.get("heldout_loss"),
                           **{key: n.card[key] for key in PROVENANCE_KEYS if key in n.card}}
                          for n, w, name in zip(nets, weights, names)]
    card["same_patterns_as"] = pattern_twins_of(nets)
    if rig is not None and heldout_batches > 0:
        ev = evaluate_model(net, rig, n_batches=heldout_batches)
        card["heldout_loss"] = {key: ev[key] for key in ("l_main", "stderr", "k", "batches", "seed")}
    return save_model(net, out_dir, card, overwrite=overwrite)
