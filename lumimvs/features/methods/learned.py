"""``features``: the paper's learned transform of the pattern photos, reduced by PCA.

Per view, the network's measurements are rebuilt from the pos/neg pattern photos per colour
channel, the network runs on the object's pixels in memory-bounded batches, and the per-channel
features are concatenated (3 x 16 = 48-d for RGB); ``lumimvs.features.transform`` then fits one
PCA over all pixels of all views.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from lumimvs.errors import LumimvsError
from lumimvs.features.registry import VIEW_INVARIANT_MEAN_SIGMA, FeatureMethod, register
from lumimvs.features.smoothing import masked_gaussian
from lumimvs.features.transform import resolve_device, transform_measurements


def photographed_model_sha(capture, model) -> str | None:
    """The weights checksum of ``model``; ``LumimvsError`` if the capture's ``model`` photos record
    that they show the patterns of other weights (a capture simulated with an older model)."""
    from lumimvs.model.network import load_model, read_model_card, resolve_model_dir

    folder = resolve_model_dir(model)
    card = read_model_card(folder)
    if card.get("rig_fingerprint") not in (None, capture.rig.fingerprint()):
        load_model(folder, rig=capture.rig)  # raises the rig mismatch, the error that explains
    sha = card.get("weights_sha256")
    if not capture.has_set("model"):
        return sha
    meta = capture.pattern_set("model").meta
    shown = meta.get("weights_sha256")
    if shown is None or sha is None or shown == sha or same_patterns_as(card, shown):
        return sha
    if meta.get("patterns_sha256") is None or meta["patterns_sha256"] != load_model(folder, rig=capture.rig).patterns_sha256():
        raise LumimvsError(f"{capture.root / 'capture.json'}: its 'model' photos show the patterns of the model "
                           f"with weights {shown[:12]} ({capture.pattern_set('model').meta.get('model', '?')}), not of "
                           f"{folder} ({sha[:12]}); re-simulate the capture with this model or pass the one it was taken with")
    return sha


def same_patterns_as(card: dict, weights_sha256: str) -> bool:
    """Whether the model of ``card`` has the pattern layers of the model with ``weights_sha256``
    (``lumimvs.model.model_files.pattern_twins``: a ``--freeze-patterns`` fine-tune of it, or an
    average that lists it), so that it reads the photos taken with that model's patterns.
    (Captures that record their patterns' digest, ``patterns_sha256``, are read by any model with
    those patterns, siblings too; this rule serves the captures made before.)"""
    from lumimvs.model.model_files import pattern_twins

    return weights_sha256 in pattern_twins(card)


@register
class Learned(FeatureMethod):
    """The learned photometric features (the same in every view by training)."""

    name = "features"
    mean_sigma = VIEW_INVARIANT_MEAN_SIGMA
    uses_model = True
    always_pca = True
    per_view_tasks = True
    """``lumimvs.features.transform.run`` runs the network of each view as a task of its own
    (``view_task``) on the current executor; the PCA over all views is fitted afterwards."""

    def model_sha(self, capture, cfg):
        return photographed_model_sha(capture, cfg.model)

    def check(self, capture, cfg) -> None:
        """What ``view_features`` refuses before any view runs: no ``model`` set, ``--pca`` too large."""
        from lumimvs.model.network import load_model

        net = load_model(cfg.model, rig=capture.rig)
        _check(capture, cfg, net)

    def view_task(self, capture, cfg, v: int, mask: np.ndarray, rng: np.random.Generator):
        """View ``v`` alone (a task: loads the model itself): ``(features (N, C * d), mask, saturated)``,
        the same as ``view_features`` makes for the view when ``rng`` is in the same state."""
        from lumimvs.model.network import load_model

        device = resolve_device(cfg.device)
        net = load_model(cfg.model, rig=capture.rig).to(device).eval()
        return _view(net, device, capture, cfg, v, mask, rng)

    def view_features(self, capture, cfg, masks, saturated, rng, progress):
        from lumimvs.model.network import load_model

        device = resolve_device(cfg.device)
        net = load_model(cfg.model, rig=capture.rig).to(device).eval()
        _check(capture, cfg, net)
        out = []
        for v in tqdm(range(capture.num_views), desc=self.name, unit="view", disable=not progress):
            f, masks[v], saturated[v] = _view(net, device, capture, cfg, v, masks[v], rng)
            out.append(f)
        return out


def _check(capture, cfg, net) -> None:
    if not capture.has_set("model"):
        raise LumimvsError(f"{capture.root}: no 'model' pattern set to rebuild measurements from")
    dim = capture.image.channels * net.config.out_dim()
    if cfg.pca_components > dim:
        raise LumimvsError(f"--pca {cfg.pca_components}: the features have {dim} channels "
                           f"({capture.image.channels} x {net.config.out_dim()}); keep at most {dim}")


def _view(net, device, capture, cfg, v: int, mask: np.ndarray, rng: np.random.Generator):
    """The features of view ``v``'s object pixels, its mask after ``take_saturated`` and the saturated count."""
    meas = capture.measurements(v, "model")
    mask, saturated = capture.take_saturated(v, mask, cfg.mask_saturated)
    meas = masked_gaussian(meas, mask, cfg.measurement_blur)[mask]                                       # (N, C, m)
    if cfg.measurement_noise > 0:
        meas = meas * rng.normal(1.0, cfg.measurement_noise, size=meas.shape).astype(np.float32)
    theta = capture.theta(v)
    return transform_measurements(net, meas, np.array([np.cos(theta), np.sin(theta)]), cfg.batch, device), mask, saturated
