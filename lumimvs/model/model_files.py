"""A model on disk: a folder with ``model.pt`` (the state dict) and ``model.json`` (the model card:
format, network configuration, checksum of ``model.pt``, rig fingerprint, training facts); where the
shipped model is, and loading with the checks that keep a wrong or damaged model from running."""

from __future__ import annotations

import datetime
import hashlib
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.files import atomic_path, check_writable, read_json_document, write_text_atomic
from lumimvs.io.provenance import file_sha256
from lumimvs.model.feature_net import FeatureNet
from lumimvs.model.network_config import NetworkConfig

MODEL_FORMAT = "lumimvs.model"
MODEL_VERSION = 1
WEIGHTS_FILE = "model.pt"
CARD_FILE = "model.json"


class RigMismatchError(LumimvsError):
    """A model is used with a rig other than the one it was trained for."""


def _jsonable(o):
    if isinstance(o, (np.generic,)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, torch.Tensor):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")



def save_model(net: FeatureNet, directory: str | Path, card: dict[str, Any] | None = None,
               overwrite: bool = False) -> Path:
    """Write ``directory/model.pt`` (state dict, CPU tensors) and ``directory/model.json`` (model card).

    The card holds ``format``, ``version``, ``config``, ``n_patterns``, ``weights`` (file name),
    ``weights_sha256`` (so a truncated or swapped ``model.pt`` is caught on load), ``created``
    (UTC, ISO 8601, unless ``card`` gives it) and every entry of ``card`` — by convention
    ``rig_fingerprint``, ``rig_name``, ``steps``, ``heldout_loss``. ``model.json`` is written last,
    so its presence marks a complete model. Returns the path of ``model.json``.

    Raises ``OutputExistsError`` if either file exists and ``overwrite`` is False.
    """
    directory = Path(directory)
    pt_path, json_path = directory / WEIGHTS_FILE, directory / CARD_FILE
    check_writable(pt_path, overwrite)
    check_writable(json_path, overwrite)
    doc: dict[str, Any] = {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "config": net.config.to_dict(),
        "n_patterns": 0 if net.config.raw_mode else net.config.n_measurements,
        "weights": WEIGHTS_FILE,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    card = dict(card or {})
    clash = sorted((set(card) & set(doc)) - {"created"})
    if clash:
        raise ValueError(f"card entries would replace reserved keys: {clash}")
    state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
    payload = io.BytesIO()  # a file object: the archive's inner folder is not named after the temporary file,
    torch.save(state, payload)  # so the same weights are the same bytes (and checksum) wherever they are saved
    data = payload.getvalue()
    with atomic_path(pt_path) as tmp:
        tmp.write_bytes(data)
    digest = hashlib.sha256(data).hexdigest()
    doc.update(card)
    doc["weights_sha256"] = digest
    return write_text_atomic(json_path, json.dumps(doc, indent=2, default=_jsonable) + "\n")


def read_model_card(directory: str | Path) -> dict[str, Any]:
    """The validated ``model.json`` of a model folder (``FormatError`` naming the file otherwise)."""
    json_path = Path(directory) / CARD_FILE
    card = read_json_document(json_path, MODEL_FORMAT, MODEL_VERSION, "not a model folder?")
    if "config" not in card:
        raise FormatError(json_path, "config", "missing")
    return card


def pattern_twins(card: dict[str, Any]) -> list[str]:
    """Weights checksums of the other models known to have the lighting patterns of the model of
    ``card``: the start model of a ``--freeze-patterns`` fine-tune (its patterns stay bit-identical,
    ``tests/train/test_trainer.py``) with the start model's own twins (``init_model.pattern_twins``,
    recorded when the run started: a fine-tune of an average reads its members' photos), and those
    an averaged model lists (``same_patterns_as``, ``lumimvs.train.averaging``). A model with these
    patterns reads photos taken with theirs."""
    init = card.get("init_model") or {}
    frozen = bool((card.get("train_config") or {}).get("freeze_patterns"))
    inherited = [init.get("weights_sha256"), *(init.get("pattern_twins") or ())] if frozen else []
    shas = [*inherited, *card.get("same_patterns_as", ())]
    return [sha for sha in dict.fromkeys(shas) if isinstance(sha, str)]


def training_config(card: dict[str, Any]) -> dict[str, Any]:
    """The training settings (generator and loss) of the model of ``card``: its ``train_config``, or for
    an average (``lumimvs.train.averaging``), which has none of its own, that of its heaviest model.
    Empty when the card does not say."""
    if card.get("train_config"):
        return card["train_config"]
    parts = card.get("average_of") or []
    return training_config(max(parts, key=lambda e: e.get("weight", 0.0))) if parts else {}


#: The model shipped with lumimvs (``--model default``, and what commands use when given none).
DEFAULT_MODEL_DIR = Path(__file__).resolve().parents[1] / "models" / "default"


def resolve_model_dir(spec: str | Path | None) -> Path:
    """``None`` or ``"default"`` -> the shipped model; a training run folder -> its ``model/``."""
    if spec is None or str(spec) == "default":
        if not (DEFAULT_MODEL_DIR / CARD_FILE).is_file():
            raise LumimvsError(f"{DEFAULT_MODEL_DIR}: this install ships no default model yet; "
                               "train one (lumimvs train) and pass --model")
        return DEFAULT_MODEL_DIR
    path = Path(spec)
    if not (path / CARD_FILE).exists() and (path / "model" / CARD_FILE).is_file():
        return path / "model"
    return path


def load_model(directory: str | Path | None, rig=None) -> FeatureNet:
    """Load a model folder written by ``save_model``, on the CPU, in evaluation mode.

    The card is available as ``net.card``. Move the model with ``net.to(device)``.

    Args:
        directory: the model folder, a training run folder, or ``None`` / ``"default"`` for the
            shipped model.
        rig: optional ``lumimvs.rig.rig.Rig`` the model is to be used with; refused
            (``RigMismatchError``) if its ``fingerprint()`` differs from the card's
            ``rig_fingerprint`` or its LED count from the configuration's ``n_leds``.

    Raises:
        LumimvsError naming the file: missing, not valid, truncated, no or another checksum, weights
        that do not fit the configuration, or a rig mismatch.
    """
    directory = resolve_model_dir(directory)
    json_path, pt_path = directory / CARD_FILE, directory / WEIGHTS_FILE
    card = read_model_card(directory)
    try:
        config = NetworkConfig.from_dict(card["config"])
    except FormatError as e:
        raise FormatError(json_path, f"config.{e.field}" if e.field else "config", e.problem) from None
    except TypeError as e:
        raise FormatError(json_path, "config", str(e)) from None

    if rig is not None:
        want, have = card.get("rig_fingerprint"), rig.fingerprint()
        if want is not None and want != have:
            raise RigMismatchError(
                f"{json_path}: the model was trained for rig {card.get('rig_name', '?')!r} (fingerprint {want}), "
                f"not for rig {rig.name!r} (fingerprint {have})")
        if config.n_leds is not None and config.n_leds != rig.n_leds:
            raise RigMismatchError(f"{json_path}: the model expects {config.n_leds} LEDs, rig {rig.name!r} has {rig.n_leds}")

    if not pt_path.is_file():
        raise FormatError(pt_path, None, "no such file")
    want_sha = card.get("weights_sha256")
    if not isinstance(want_sha, str):  # without it a swapped model.pt would run unnoticed
        raise FormatError(json_path, "weights_sha256", f"missing or not a string (the checksum of {WEIGHTS_FILE} that "
                          "loading checks); a model written by lumimvs always has one")
    if file_sha256(pt_path) != want_sha:
        raise FormatError(pt_path, None, f"contents do not match the checksum in {CARD_FILE} (truncated or replaced?)")
    try:
        state = torch.load(pt_path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for bad files
        raise FormatError(pt_path, None, f"cannot be read as a PyTorch state dict ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict):
        raise FormatError(pt_path, None, "expected a state dict")
    net = FeatureNet(config)
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise FormatError(pt_path, None, f"weights do not fit the configuration in {CARD_FILE} ({e})") from None
    net.eval()
    net.card = card
    return net
