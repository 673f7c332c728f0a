"""The photos of a simulated capture as LED values: the pattern sets (the model's learned patterns
split into positive and negative photos, a pattern matrix from a file, full-on, one box face at a
time), their photo names and the ``(L, n_photos)`` matrix the renderer multiplies lumitexels by."""

from __future__ import annotations

import numpy as np

from lumimvs.capture.format import PatternSet
from lumimvs.errors import LumimvsError
from lumimvs.rig import FACES, BoxLayout, Rig


def _model_patterns(model_dir: str | None, rig: Rig) -> tuple[np.ndarray, dict]:
    """The model's normalised patterns ``(m, L)`` in float64, and what the capture records of them."""
    from lumimvs.model.model_files import load_model, read_model_card, resolve_model_dir

    model_dir = resolve_model_dir(model_dir)
    net = load_model(model_dir, rig=rig)
    card = read_model_card(model_dir)
    W = net.pattern_matrix().detach().cpu().numpy().astype(np.float64)
    meta = {"model": str(model_dir), "weights_sha256": card.get("weights_sha256"), "patterns_sha256": net.patterns_sha256(),
            "m_sensitive": net.config.m_sensitive if net.config.has_sensitive else 0,
            "m_insensitive": net.config.m_insensitive if net.config.has_insensitive else 0}
    return W, meta


def _load_pattern_file(path: str, n_leds: int) -> np.ndarray:
    """The ``(m, n_leds)`` finite float matrix in a ``.npy`` file, or a ``LumimvsError`` naming it."""
    try:
        W = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise LumimvsError(f"{path}: not a readable .npy pattern matrix ({e})") from None
    if W.ndim != 2 or W.shape[1] != n_leds or not np.issubdtype(W.dtype, np.number):
        raise LumimvsError(f"{path}: expected a numeric matrix of shape (m, {n_leds}), got {W.dtype} {W.shape}")
    if not np.all(np.isfinite(W)):
        raise LumimvsError(f"{path}: the pattern matrix holds NaN or infinite values")
    return W.astype(np.float64)


def build_pattern_sets(cfg, rig: Rig) -> tuple[list[PatternSet], list[str], np.ndarray]:
    """Pattern sets, photo names and the ``(L, n_photos)`` LED-value matrix of all photos, for the
    ``patterns``, ``model`` and ``pattern_file`` of a ``SimulateConfig`` ``cfg``."""
    from lumimvs.model.patterns import split_patterns

    sets, names, cols = [], [], []
    for kind in cfg.patterns:
        if kind in ("model", "matrix"):
            if kind == "model":
                W, meta = _model_patterns(cfg.model, rig)
                prefix = "pattern"
            else:
                if not cfg.pattern_file:
                    raise LumimvsError("pattern set 'matrix' needs a pattern file (.npy, shape (m, LEDs))")
                W = _load_pattern_file(cfg.pattern_file, rig.n_leds)
                meta, prefix = {"file": str(cfg.pattern_file)}, "matrix"
            pos, neg, sp, sn = split_patterns(W)
            pos_names, neg_names, photos = [], [], []
            for i in range(len(W)):
                pn = f"{prefix}_{i:02d}_pos"
                pos_names.append(pn)
                photos.append(pn)
                cols.append(pos[i])
                if sn[i] > 0:
                    nn = f"{prefix}_{i:02d}_neg"
                    neg_names.append(nn)
                    photos.append(nn)
                    cols.append(neg[i])
                else:
                    neg_names.append(None)
            sets.append(PatternSet(kind, "linear", photos, pos_names, neg_names, sp, sn, meta))
            names += photos
        elif kind == "fullon":
            sets.append(PatternSet("fullon", "fullon", ["fullon"]))
            names.append("fullon")
            cols.append(np.ones(rig.n_leds))
        elif kind == "faces":
            if not isinstance(rig.leds.layout, BoxLayout):
                raise LumimvsError("pattern set 'faces' needs a box-layout rig")
            face = rig.leds.layout.face_index()
            photos = [f"face_{f}" for f in FACES]
            sets.append(PatternSet("faces", "faces", photos))
            names += photos
            cols += [(face == i).astype(np.float64) for i in range(6)]
        else:
            raise LumimvsError(f"unknown pattern set {kind!r} (model, fullon, faces, matrix)")
    return sets, names, np.stack(cols, axis=1).astype(np.float32)
