"""Photos -> per-pixel feature maps for the MVS, by a registered method (``lumimvs.features.registry``).

The method makes per-view feature vectors of the object's pixels (``features``: the learned
transform, ``lumimvs.features.methods.learned``; ``fullon``, ``albedo-normal``, ``oracle``: a
baseline image each, ``lumimvs.features.methods``); a PCA over all pixels of all views then reduces
them to ``pca_components`` channels (always for the learned features, otherwise when the method has
more channels: albedo-normal's 6 become 4, so that the MVS sees as many channels as for the
features and runs the 4-channel fast kernel; docs/results.md compares 6 against 4).

Output folder::

    OUT/features/NN.npy     (H, W, C) float32 feature map, 0 off the mask
    OUT/features/NN.png     the first three channels as colour, for people
    OUT/features/pca.json   the PCA (features, albedo-normal)
    OUT/masks/NN.png        the object mask used (8-bit)
    OUT/features/config.json
    OUT/features/partial/   while the stage runs (a method with per-view tasks): per view its raw
                            features, final mask and saturated count (NN.npz), written by its task;
                            a rerun after a kill keeps the views there; removed when the stage ends

A method with ``per_view_tasks`` (the learned features) runs one task per view on the current
executor (``lumimvs.executors``): the network on the view's measurements, its raw features written
to ``partial/NN.npz`` atomically; the driver then fits the one PCA over all views (the same samples
and seed as in one process) and writes the maps. ``measurement_noise`` draws from one generator
across the views in order, so with it each view's task waits for the previous one and starts from
the generator state that one saved.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lumimvs.capture.format import Capture, load_capture
from lumimvs.cli_config import check_bounds
from lumimvs.cli_types import BATCH, NON_NEGATIVE, NON_NEGATIVE_INT, bounded, check_number
from lumimvs.cli_types import PCA as PCA_RANGE
from lumimvs.errors import FormatError, LumimvsError
from lumimvs.features.maps import write_feature_maps
from lumimvs.features.pca import PCA, fit_pca
from lumimvs.features.registry import get_method, method_names
from lumimvs.features.smoothing import auto_blur
from lumimvs.io.files import atomic_path, check_output_dir, load_npy, write_json_atomic
from lumimvs.io.provenance import capture_identity, check_rerun


@dataclass
class FeatureConfig:
    """How to turn a capture into feature maps."""

    method: str = "features"
    """A registered method (``lumimvs.features.registry``): ``features`` (learned transform + PCA),
    ``fullon`` or ``albedo-normal`` (baselines), ``oracle`` (view-invariant texture from a simulated
    capture's ground truth: the stereo's ceiling), or one registered by other code."""
    model: str | None = None
    """Model folder for ``features`` (``None`` / ``"default"``: the shipped model)."""
    pca_components: int = bounded(4, PCA_RANGE)
    """Channels kept by the PCA (the paper: 4)."""
    batch: int = bounded(16384, BATCH)
    """Pixels per network forward pass (memory: ~batch x 1024 x 4 bytes per layer)."""
    device: str = "auto"
    """``auto`` (CUDA if available), ``cpu`` or ``cuda``."""
    measurement_noise: float = bounded(0.0, NON_NEGATIVE)
    """Multiply the rebuilt measurements by N(1, sigma) (the paper's robustness study)."""
    measurement_blur: float | str = "auto"
    """Smooth the rebuilt measurements over the object's pixels by a Gaussian of this many pixels
    before the network (``lumimvs.features.smoothing``; 0: off, the paper's), or ``"auto"`` (the
    default): by ``AUTO_BLUR_SIGMA`` if the capture's measured pixel noise is above
    ``AUTO_BLUR_NOISE``, else 0 (``smoothing.auto_blur``; what it found is in ``config.json``).
    Every capture of our own renderer stays below the threshold; a path tracer's photos do not."""
    seed: int = bounded(0, NON_NEGATIVE_INT)
    """Seed of ``measurement_noise`` and of the PCA subsample."""
    mask_saturated: bool = False
    """Take saturated pixels (a PNG photo at its maximum value) out of the object masks. Off by
    default: a clipped value is still the camera's best reading of a highlight, and removing the
    pixels punches holes at every highlight (the virtual lightstage's own 16-bit captures clip a few
    pixels per view there). Either way they are counted per view in ``config.json``."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def validate(self) -> None:
        """``LumimvsError`` naming the field for a value the command line would refuse too (the
        fields' bounds: ``check_bounds``)."""
        if self.method not in method_names():
            raise LumimvsError(f"unknown method {self.method!r}; use one of {', '.join(method_names())}")
        check_bounds(self)
        if self.measurement_blur != "auto":
            if isinstance(self.measurement_blur, str):
                raise LumimvsError(f"FeatureConfig.measurement_blur: {self.measurement_blur!r} is neither a number "
                                   "of pixels nor 'auto'")
            check_number("FeatureConfig", "measurement_blur", self.measurement_blur, NON_NEGATIVE)


class ScreenedCapture(Capture):
    """A capture whose photos are screened as they are read.

    NaN, inf or negative values (float TIFF) are refused naming the file: they are no radiance, and
    one of them turns every feature it reaches into garbage. Saturated pixels (an integer photo at
    its maximum value in any channel) are collected per view in ``saturated``: ``run`` counts them
    and, with ``FeatureConfig.mask_saturated``, takes them out of the view's object mask (the
    surface there is then matched from the other views, whose highlights lie elsewhere).
    """

    saturated: dict

    @classmethod
    def of(cls, capture: Capture) -> ScreenedCapture:
        out = cls(**{f.name: getattr(capture, f.name) for f in dataclasses.fields(capture)})
        out.saturated = {}
        return out

    def photo(self, v: int, name: str) -> np.ndarray:
        x = super().photo(v, name)
        if self.image.file_type == "tiff":
            bad = int(np.count_nonzero(~np.isfinite(x)))
            if bad:
                raise FormatError(self.photo_path(v, name), None, f"{bad} NaN/inf values (lumimvs capture check "
                                  "lists every bad photo)")
            neg = int(np.count_nonzero(x < 0))
            if neg:
                raise FormatError(self.photo_path(v, name), None, f"{neg} negative values (lumimvs capture check "
                                  "lists every bad photo)")
        else:  # the maximum pixel value decodes to exactly 1 (linear and sRGB), times the photo's scale
            sat = np.any(x >= np.float32(self.photo_scale[name]), axis=-1)
            self.saturated[v] = sat if v not in self.saturated else self.saturated[v] | sat
        return x

    def take_saturated(self, v: int, mask: np.ndarray, remove: bool) -> tuple[np.ndarray, int]:
        """The saturated object pixels of view ``v`` read so far: ``mask`` without them if ``remove``
        (else ``mask``), and their count."""
        sat = self.saturated.pop(v, None)
        if sat is None:
            return mask, 0
        removed = int(np.count_nonzero(mask & sat))
        if not remove:
            return mask, removed
        if removed and removed == int(np.count_nonzero(mask)):
            raise LumimvsError(f"{self.view_dir(v)}: every object pixel is saturated in some photo; retake the "
                               "view with a shorter exposure")
        return mask & ~sat, removed


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise LumimvsError("--device cuda: no CUDA device is available")
    return torch.device(name)


def estimate_mask(photos: np.ndarray) -> np.ndarray:
    """Object mask ``(H, W)`` from photos ``(n, H, W, C)``: Otsu's threshold of log total brightness."""
    s = np.log1p(photos.sum(axis=(0, 3)) / max(photos.mean(), 1e-30))
    return s > otsu_threshold(s.ravel())


def otsu_threshold(x: np.ndarray, bins: int = 256) -> float:
    """The threshold maximising the between-class variance of ``x`` (Otsu 1979)."""
    hist, edges = np.histogram(x, bins=bins)
    p = hist / max(hist.sum(), 1)
    centres = (edges[:-1] + edges[1:]) / 2
    w0 = np.cumsum(p)
    mu = np.cumsum(p * centres)
    w1 = 1 - w0
    between = ((mu[-1] * w0 - mu) ** 2 / np.maximum(w0 * w1, 1e-30))[:-1]
    # well-separated classes give a plateau of equal maxima: take its middle, not its first bin
    best = np.flatnonzero(between >= between.max() * (1 - 1e-9))
    return float(centres[best].mean())


def view_mask(capture: Capture, v: int) -> np.ndarray:
    m = capture.mask(v)
    if m is None:
        set_name = capture.pattern_sets[0].name
        m = estimate_mask(capture.photos(v, set_name))
    if not m.any():
        raise LumimvsError(f"{capture.view_dir(v)}: the object mask is empty")
    return m


def transform_measurements(net, meas: np.ndarray, view_spec: np.ndarray, batch: int, device: torch.device) -> np.ndarray:
    """Measurements ``(N, C, m)`` of one view -> features ``(N, C * d)`` (per channel, concatenated)."""
    n, C, m = meas.shape
    d = net.config.out_dim()
    out = np.empty((n, C, d), np.float32)
    view = torch.as_tensor(view_spec, dtype=torch.float32, device=device)
    flat = meas.reshape(n * C, m)
    with torch.inference_mode():
        for s in range(0, n * C, batch):
            x = torch.as_tensor(flat[s:s + batch], dtype=torch.float32, device=device)
            f = net.fast_features(x, view)  # inference-only fast path, same features (lumimvs.model.inference)
            out.reshape(n * C, d)[s:s + batch] = f.cpu().numpy()
    return out.reshape(n, C * d)


def feature_view(method_name: str, capture_dir: str, cfg: FeatureConfig, v: int, path: str,
                 rng_from: str | None) -> int:
    """The task of view ``v`` of a method with ``per_view_tasks``: its raw features, mask after
    saturation and saturated count into ``path`` (``partial/NN.npz``, atomically), with the state of
    the noise generator after the view. ``rng_from``: the previous view's file, whose generator
    state this view continues (``None``: a generator seeded with ``cfg.seed``)."""
    capture = ScreenedCapture.of(load_capture(capture_dir))
    rng = np.random.default_rng(cfg.seed)
    if rng_from is not None:
        with np.load(rng_from) as prev:
            rng.bit_generator.state = json.loads(str(prev["rng_state"]))
    feats, mask, saturated = get_method(method_name).view_task(capture, cfg, v, view_mask(capture, v), rng)
    with atomic_path(Path(path)) as tmp:
        np.savez(tmp, features=feats, mask=mask, saturated=np.int64(saturated),
                 rng_state=np.array(json.dumps(rng.bit_generator.state)))
    return v


def _features_by_tasks(method, cfg: FeatureConfig, capture: Capture, scratch: Path, key: dict, overwrite: bool,
                       progress: bool, executor) -> tuple[list, list, list]:
    """``feature_view`` of every view not yet in ``scratch`` (a folder of another ``key`` is emptied
    first) on ``executor``; returns per view the features, masks and saturated counts."""
    from lumimvs import executors

    method.check(capture, cfg)
    key_file = scratch / "key.json"
    key = json.loads(json.dumps(key))  # as read back
    if scratch.exists() and (overwrite or not key_file.is_file() or json.loads(key_file.read_text()) != key):
        shutil.rmtree(scratch)
    if not key_file.is_file():
        write_json_atomic(key_file, key)
    ex = executor or executors.current()
    V = capture.num_views
    path = lambda v: scratch / f"{v:02d}.npz"  # noqa: E731
    chained = cfg.measurement_noise > 0  # one generator across the views, in order
    gpu = resolve_device(cfg.device).type == "cuda"
    futures, prev = [], None
    for v in range(V):
        if path(v).is_file():
            prev = None
            continue
        rng_from = str(path(v - 1)) if chained and v > 0 else None
        prev = ex.submit(feature_view, method.name, str(capture.root), cfg, v, str(path(v)), rng_from, gpu=gpu,
                         after=[prev] if chained and prev is not None else [])
        futures.append(prev)
    ex.gather(futures, desc=method.name, progress=progress)
    per_view, masks, saturated = [], [], []
    for v in range(V):
        with np.load(path(v)) as z:
            per_view.append(z["features"])
            masks.append(z["mask"])
            saturated.append(int(z["saturated"]))
    return per_view, masks, saturated


def _resolve_blur(cfg: FeatureConfig, method, capture: Capture) -> tuple[FeatureConfig, dict | None]:
    """``cfg`` with a number for ``measurement_blur = "auto"`` (a method without measurements: 0),
    and the record of what was found (``None`` when nothing was asked)."""
    if cfg.measurement_blur != "auto":
        return cfg, None
    if not method.uses_model:
        return dataclasses.replace(cfg, measurement_blur=0.0), None
    views = sorted({0, capture.num_views // 2})
    found = auto_blur([(capture.measurements(v, "model"), view_mask(capture, v)) for v in views])
    for v in views:  # the views' own tasks read their photos again and count their saturated pixels then
        capture.saturated.pop(v, None)
    return dataclasses.replace(cfg, measurement_blur=found["sigma"]), {**found, "views": views}


def run(cfg: FeatureConfig, capture_dir: str | Path, out_dir: str | Path, overwrite: bool = False,
        progress: bool = True, executor=None) -> Path:
    """Write ``OUT/features/NN.npy`` for every view of the capture; returns ``OUT/features``.

    ``config.json`` (written last) records what the maps were made from (``made_from``: the
    capture's identity and the model weights, ``lumimvs.io.provenance``) and the settings; a rerun
    returns the maps only if both are the same, and refuses otherwise unless ``overwrite``.
    ``executor``: where the per-view tasks of a method with ``per_view_tasks`` run (default:
    ``lumimvs.executors.current()``)."""
    cfg.validate()
    out = check_output_dir(out_dir)
    capture = ScreenedCapture.of(load_capture(capture_dir))
    fdir = out / "features"
    done = fdir / "config.json"
    method = get_method(cfg.method)
    model_sha = method.model_sha(capture, cfg)
    made_from = {"capture": capture_identity(capture), "model_sha256": model_sha}
    if done.exists() and not overwrite:  # finished earlier (config.json is written last)
        same_model = lambda d: {**d, "model": d.get("model") or "default"}  # noqa: E731 (None is the shipped model)
        old = json.loads(done.read_text())
        old_from = old.get("made_from")
        if old_from is None and old.get("model_sha256", model_sha) != model_sha:  # an older record with weights
            old_from = {**made_from, "model_sha256": old["model_sha256"]}
        # a model recorded by its weights' digest is the same model wherever its folder now lies
        ignore = ("device", "batch") + (("model",) if model_sha is not None and old_from else ())
        check_rerun(done, old_from, made_from, same_model(old.get("config", {})), same_model(cfg.to_dict()),
                    ignore, later={"mask_saturated": False, "measurement_blur": 0.0}, legacy_path=(old.get("capture"), str(capture.root)))
        for v in range(capture.num_views):  # a map deleted or cut short since: refuse rather than hand it on
            load_npy(fdir / f"{v:02d}.npy", ndim=3, mmap=True)
        return fdir
    V = capture.num_views
    scratch = fdir / "partial"
    work, blur = _resolve_blur(cfg, method, capture)
    if getattr(method, "per_view_tasks", False):
        key = {"made_from": made_from, "config": work.to_dict()}
        per_view, masks, saturated = _features_by_tasks(method, work, capture, scratch, key, overwrite, progress,
                                                        executor)
    else:
        masks = [view_mask(capture, v) for v in range(V)]
        saturated = [0] * V
        rng = np.random.default_rng(cfg.seed)
        per_view = method.view_features(capture, work, masks, saturated, rng, progress)
    pca: PCA | None = None
    if method.always_pca or per_view[0].shape[1] > cfg.pca_components:
        pca = fit_pca(np.concatenate(per_view), cfg.pca_components, seed=cfg.seed)
        per_view = [pca.transform(f) for f in per_view]
    written = write_feature_maps(out, per_view, masks, pca)  # no map is written before every photo has been read
    doc = {"method": cfg.method, "config": cfg.to_dict(), "capture": str(capture.root), "views": V,
           **written, "made_from": made_from,
           "saturated_pixels": {"total": int(sum(saturated)), "per_view": saturated,
                                "masked_out": cfg.mask_saturated}}
    if blur is not None:
        doc["measurement_blur"] = blur
    if model_sha is not None:
        doc["model_sha256"] = model_sha
    if pca is not None:
        doc["pca_explained_fraction"] = pca.to_dict()["explained_fraction"]
    write_json_atomic(done, doc)
    shutil.rmtree(scratch, ignore_errors=True)
    return fdir
