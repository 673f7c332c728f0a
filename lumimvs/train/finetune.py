"""Fine-tuning: start a run from a model folder's weights (``TrainConfig.init``).

The init model is recorded (path, weights checksum, steps, held-out loss) when the run first
starts, and checked again when its weights are loaded, so a model replaced in the meantime is refused.
"""

from __future__ import annotations

from typing import Any

from lumimvs.errors import FormatError
from lumimvs.model.model_files import pattern_twins
from lumimvs.model.network import FeatureNet, NetworkConfig, load_model, read_model_card, resolve_model_dir


def init_record(spec: str, netcfg: NetworkConfig) -> dict[str, Any]:
    """What the model folder ``spec`` is (from its card), checked before the run writes anything:
    ``FormatError`` naming its card if its network is not ``netcfg`` (noise settings aside)."""
    folder = resolve_model_dir(spec)
    card = read_model_card(folder)
    want, have = netcfg.to_dict(), card["config"]
    diff = sorted(k for k in want if k not in ("noise_sigma", "sensor_noise") and want[k] != have.get(k))
    if diff:
        raise FormatError(folder / "model.json", "config", "its network is not this run's ("
                          + "; ".join(f"{k}: {have.get(k)!r} there, {want[k]!r} here" for k in diff[:4]) + ")")
    twins = pattern_twins(card)  # the photos its patterns read, which a frozen fine-tune of it reads too
    return {"model": str(spec), **{key: card.get(key) for key in ("weights_sha256", "steps", "heldout_loss", "trained")},
            **({"pattern_twins": twins} if twins else {})}


def load_init(net: FeatureNet, spec: str, record: dict[str, Any]) -> None:
    """Start ``net`` from the weights of the model folder ``spec``; ``FormatError`` naming its card if
    they are not the weights the run recorded (``init_record``)."""
    folder = resolve_model_dir(spec)
    src = load_model(folder)
    if src.card.get("weights_sha256") != record.get("weights_sha256"):
        raise FormatError(folder / "model.json", "weights_sha256", f"is not the {record.get('weights_sha256')!r} "
                          "this run started from (the model was replaced since); start a new run")
    net.load_state_dict(src.state_dict(), strict=True)


def card_steps_with_init(steps: dict[str, int], record: dict[str, Any]) -> dict[str, int]:
    """``steps`` with ``total_with_init``: the init model's own training counted in (a fine-tune of a
    fine-tune counts both), when its card says how long that was."""
    init_steps = record.get("steps") or {}
    before = init_steps.get("total_with_init", init_steps.get("total"))
    return {**steps, "total_with_init": before + steps["total"]} if isinstance(before, int) else steps
