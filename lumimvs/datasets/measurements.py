"""What the stereo matches in a DiLiGenT-MV object (``MEASUREMENTS``, by ``--method``), from the photos
divided by the light intensities:

* ``features`` (the paper): the raw-input network of ``lumimvs diligent train`` applied per colour
  channel to the vector of the model's lights (3 x 16 = 48-d), PCA over all pixels of all views
  to ``pca_components`` channels;
* ``mean-photo`` (the baseline, like the lightstage's ``fullon``): the mean of the photos under
  all 96 lights, converted to grey (Rec. 709 luma), what ordinary MVS would match.

They are not methods of ``lumimvs.features.registry``: its names are the choices of
``lumimvs reconstruct`` on a capture, and these read a DiLiGenT-MV object's 96 photos per view.
``cfg`` is a ``lumimvs.datasets.reconstruct.DiligentReconstructConfig``.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from lumimvs.datasets.diligent_mv import DiligentObject
from lumimvs.errors import LumimvsError
from lumimvs.features.pca import fit_pca
from lumimvs.features.transform import resolve_device, transform_measurements

LUMA = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)


def _model_input_median(card: dict) -> float | None:
    return (card.get("diligent") or {}).get("input_median")


def mean_photo_features(cfg, obj: DiligentObject, masks, progress: bool):
    """``mean-photo``: per view the grey mean of all photos at the masked pixels, ``(N_v, 1)``; no PCA."""
    per_view = []
    for v in tqdm(range(obj.num_views), desc="mean photo", unit="view", disable=not progress):
        mean = obj.photos(v).mean(axis=0)                        # (H, W, 3)
        per_view.append((mean @ LUMA)[masks[v]][:, None])
    return per_view, None, {"method": cfg.method}


def raw_olat_features(cfg, obj: DiligentObject, masks, progress: bool):
    """``features``: the raw-input network per colour channel on the model's lights, then one PCA
    over all views: per view ``(N_v, pca_components)``, the PCA and a JSON-able record."""
    from lumimvs.model.network import load_model, resolve_model_dir

    if cfg.model is None:
        raise LumimvsError("method 'features' needs a model (--model RUN, from lumimvs diligent train)")
    model_dir = resolve_model_dir(cfg.model)
    device = resolve_device(cfg.device)
    net = load_model(model_dir).to(device).eval()
    card = net.card
    if not net.config.raw_mode or "diligent" not in card:
        raise LumimvsError(f"{model_dir}: not a DiLiGenT-MV model (train one with lumimvs diligent train)")
    lights = np.asarray(card["diligent"]["lights"], dtype=int)
    if len(lights) != net.config.raw_inputs or lights.min() < 0 or lights.max() >= 96:
        raise LumimvsError(f"{model_dir / 'model.json'}: diligent.lights does not fit the network's {net.config.raw_inputs} inputs")
    specs = obj.view_specs()
    scale = 1.0
    if cfg.match_brightness and _model_input_median(card):
        meds = []
        # a few views suffice (the turntable keeps the exposure), and every photo read costs time
        for v in range(0, obj.num_views, max(1, obj.num_views // 4)):
            ph = obj.photos(v, lights)                              # (n, H, W, 3)
            meds.append(np.median(ph.mean(axis=0)[masks[v]]))
        data_med = float(np.median(meds))
        if data_med > 0:
            scale = float(_model_input_median(card)) / data_med
    info = {"method": cfg.method, "model": str(model_dir), "lights": lights.tolist(), "brightness_scale": scale}
    per_view = []
    for v in tqdm(range(obj.num_views), desc="features", unit="view", disable=not progress):
        ph = obj.photos(v, lights) * np.float32(scale)              # (n, H, W, 3)
        meas = np.ascontiguousarray(ph.transpose(1, 2, 3, 0)[masks[v]])   # (N, 3, n)
        per_view.append(transform_measurements(net, meas, specs[v], cfg.batch, device))
    pca = fit_pca(np.concatenate(per_view), cfg.pca_components)
    info["pca_explained_fraction"] = pca.to_dict()["explained_fraction"]
    return [pca.transform(f) for f in per_view], pca, info


MEASUREMENTS = {"features": raw_olat_features, "mean-photo": mean_photo_features}
"""What the stereo matches, by ``--method``: ``f(cfg, obj, masks, progress) -> (per_view, pca, info)``."""
METHODS = tuple(MEASUREMENTS)
