"""``adapted-features``: the learned features of a network adapted to the capture (``lumimvs.adapt``).

The same transform as ``features``, from an adapted model folder (``REC/adapt/round_N/model``).
Its pattern layers are the base model's (frozen in the fine-tune), so the capture's photos are
the right ones if they show the patterns of the base weights its card names
(``adaptation.base_model.weights_sha256``), or if they record the digest of the adapted model's
patterns (the base was then a sibling of the photographing model); the maps' provenance is the
adapted weights.
"""

from __future__ import annotations

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.features.registry import get_method, register

Learned = type(get_method("features"))  # looked up through the registry, so the built-in methods load in their order

NAME = "adapted-features"


@register
class AdaptedFeatures(Learned):
    """Learned features from an adapted model (``--model REC/adapt/round_N/model``)."""

    name = NAME

    def model_sha(self, capture, cfg):
        from lumimvs.model.network import read_model_card, resolve_model_dir

        if cfg.model in (None, "default"):
            raise LumimvsError(f"--method {NAME}: pass --model, an adapted model folder (REC/adapt/round_N/model)")
        folder = resolve_model_dir(cfg.model)
        card = read_model_card(folder)
        base = ((card.get("adaptation") or {}).get("base_model") or {}).get("weights_sha256")
        if not isinstance(base, str):
            raise FormatError(folder / "model.json", "adaptation.base_model.weights_sha256",
                              "missing: not an adapted model (lumimvs reconstruct --adapt writes them)")
        meta = capture.pattern_set("model").meta if capture.has_set("model") else {}
        shown = meta.get("weights_sha256")
        if shown is not None and shown != base and not self._same_patterns(meta, folder, capture.rig):
            raise LumimvsError(f"{capture.root / 'capture.json'}: its 'model' photos show the patterns of the model with "
                               f"weights {shown[:12]}, not of {base[:12]}, the base of the adapted model {folder}")
        return card.get("weights_sha256")

    @staticmethod
    def _same_patterns(meta: dict, folder, rig) -> bool:
        """Whether the photos record the pattern digest of the adapted model (then any model with
        those patterns took them: the base's parent or a sibling, as ``features`` accepts)."""
        from lumimvs.model.network import load_model

        return meta.get("patterns_sha256") is not None and meta["patterns_sha256"] == load_model(folder, rig=rig).patterns_sha256()
