"""Reconstruction and evaluation of a DiLiGenT-MV object in the dataset's own frame and units (mm).

``reconstruct``: per view, the photos (divided by the light intensities) -> per-pixel images for
the MVS, then multi-channel PatchMatch (photometric, then geometric pass) and fusion. Images:

* ``features`` (the paper): the raw-input network of ``lumimvs diligent train`` applied per colour
  channel to the vector of the model's lights (3 x 16 = 48-d), PCA over all pixels of all views
  to ``pca_components`` channels;
* ``mean-photo`` (the baseline, like the lightstage's ``fullon``): the mean of the photos under
  all 96 lights, converted to grey (Rec. 709 luma), what ordinary MVS would match.

The depth range of PatchMatch comes from the masks, not from the ground truth: the object's centre
is the point closest to the rays through the mask centroids of all views, its radius the largest
mask extent back-projected at that depth, plus 25 %.

Folder::

    REC/features/NN.npy, REC/features/pca.json, REC/masks/NN.png, REC/features/config.json
    REC/mvs/photometric/{depth,normal,cost}/NN.npy    photometric pass
    REC/mvs/{depth,normal,cost,colmap,preview}/      geometric pass (the final maps)
    REC/points.ply                                   fused points, DiLiGenT world frame, mm
    REC/reconstruct.json                             configuration and timings (written last)

Every stage is skipped when its output exists (a killed run resumes per view) unless ``overwrite``;
its record says what it was made from (``made_from``: the object folder's identity, the model
weights, the settings; ``lumimvs.io.provenance``), and files made from anything else are refused.

``evaluate``: accuracy / completeness / F-score at tau (mm) against ``mesh_Gt.ply``: accuracy
against dense samples of the whole mesh, completeness against the mesh samples that at least two
of the dataset's cameras see unoccluded (ray-cast depth maps of the mesh).
"""

from __future__ import annotations

import dataclasses
import json
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lumimvs.datasets.diligent_mv import DiligentObject, open_object
from lumimvs.errors import LumimvsError
from lumimvs.features.pca import fit_pca
from lumimvs.features.transform import resolve_device, transform_measurements
from lumimvs.io.files import OutputExistsError, atomic_path, check_output_dir, write_json_atomic
from lumimvs.io.provenance import check_rerun, folder_identity
from lumimvs.io.images import write_png
from lumimvs.io.ply import write_points_ply
from lumimvs.mvs.fusion import FusionConfig, fuse
from lumimvs.mvs.maps import read_maps
from lumimvs.mvs.patchmatch import PatchMatchConfig
from lumimvs.pipeline import load_feature_maps, patchmatch_views

METHODS = ("features", "mean-photo")
LUMA = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)


@dataclass
class DiligentReconstructConfig:
    method: str = "features"
    """``features`` (needs ``model``) or ``mean-photo`` (the baseline)."""
    model: str | None = None
    """A model folder or run folder of ``lumimvs diligent train``."""
    pca_components: int = 4
    batch: int = 16384
    device: str = "auto"
    match_brightness: bool = True
    """Scale the photos so that their median brightness is the training samples' (the model card's
    ``input_median``): the intensity-sensitive branch saw absolute values of a given range, real
    photos carry an unknown exposure. Off: the photos as read (in [0, 1] / intensity)."""
    patchmatch: PatchMatchConfig = field(default_factory=lambda: PatchMatchConfig(num_source_views=4, top_k_views=2))
    """PatchMatch options. 4 source views, best 2: the settings the DiLiGenT-MV results were measured
    with (docs/results.md); the lightstage default of 6 / 3 is not measured on its 20 views."""
    fusion: FusionConfig = field(default_factory=FusionConfig)

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("patchmatch", "fusion")}
        d["patchmatch"] = dataclasses.asdict(self.patchmatch)
        d["fusion"] = dataclasses.asdict(self.fusion)
        return d

    def feature_settings(self) -> dict:
        """The settings the feature maps depend on (the model by its weights, in ``made_from``)."""
        learned = self.method == "features"  # the mean photo is one channel: no PCA, no brightness match
        return {"method": self.method, "pca_components": self.pca_components if learned else None,
                "match_brightness": self.match_brightness if learned else None}

    def validate(self) -> None:
        from lumimvs.cli_types import BATCH, PCA, check_number

        if self.method not in METHODS:
            raise LumimvsError(f"unknown method {self.method!r}; use one of {', '.join(METHODS)}")
        check_number("DiligentReconstructConfig", "pca_components", self.pca_components, PCA)
        check_number("DiligentReconstructConfig", "batch", self.batch, BATCH)


def _model_sha(cfg: DiligentReconstructConfig) -> str | None:
    """The weights checksum of the model the features will be made with (checked again on load)."""
    if cfg.method != "features":
        return None
    from lumimvs.model.network import read_model_card, resolve_model_dir

    if cfg.model is None:
        raise LumimvsError("method 'features' needs a model (--model RUN, from lumimvs diligent train)")
    return read_model_card(resolve_model_dir(cfg.model)).get("weights_sha256")


def object_sphere(obj: DiligentObject, masks: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """Centre (object frame, mm) and radius of a sphere holding the object, from the masks alone."""
    A, b, cams = np.zeros((3, 3)), np.zeros(3), []
    for v, m in enumerate(masks):
        ys, xs = np.nonzero(m)
        cam = obj.camera(v)
        o, d = cam.pixel_rays(np.array([xs.mean(), ys.mean()]))
        P = np.eye(3) - np.outer(d, d)                 # least squares: the point nearest all centroid rays
        A += P
        b += P @ o
        cams.append((cam, xs, ys))
    c = np.linalg.solve(A, b)
    r = 0.0
    for cam, xs, ys in cams:
        uv, z = cam.project(c)
        px = np.max(np.hypot(xs - uv[0], ys - uv[1]))
        r = max(r, float(px * z / cam.K[0, 0]))
    return c, 1.25 * r


def depth_range(obj: DiligentObject, masks: list[np.ndarray]) -> tuple[float, float]:
    c, r = object_sphere(obj, masks)
    z = [float(v.R[2] @ c + v.t[2]) for v in obj.views]
    lo, hi = min(z) - r, max(z) + r
    if lo <= 0:
        raise LumimvsError(f"{obj.directory}: the object's bounding sphere reaches behind a camera; check the calibration")
    return lo, hi


def _model_input_median(card: dict) -> float | None:
    return (card.get("diligent") or {}).get("input_median")


def _feature_images(cfg: DiligentReconstructConfig, obj: DiligentObject, masks, progress: bool):
    """Per view ``(N_v, C)`` float32 values of the masked pixels, and a JSON-able record."""
    info: dict = {"method": cfg.method}
    per_view = []
    if cfg.method == "mean-photo":
        for v in tqdm(range(obj.num_views), desc="mean photo", unit="view", disable=not progress):
            mean = obj.photos(v).mean(axis=0)                        # (H, W, 3)
            per_view.append((mean @ LUMA)[masks[v]][:, None])
        return per_view, None, info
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
    info.update(model=str(model_dir), lights=lights.tolist(), brightness_scale=scale)
    for v in tqdm(range(obj.num_views), desc="features", unit="view", disable=not progress):
        ph = obj.photos(v, lights) * np.float32(scale)              # (n, H, W, 3)
        meas = np.ascontiguousarray(ph.transpose(1, 2, 3, 0)[masks[v]])   # (N, 3, n)
        per_view.append(transform_measurements(net, meas, specs[v], cfg.batch, device))
    pca = fit_pca(np.concatenate(per_view), cfg.pca_components)
    info["pca_explained_fraction"] = pca.to_dict()["explained_fraction"]
    return [pca.transform(f) for f in per_view], pca, info


def reconstruct(cfg: DiligentReconstructConfig, root: str | Path, name: str, out_dir: str | Path,
                overwrite: bool = False, progress: bool = True) -> Path:
    """Reconstruct one object into ``out_dir``; returns the path of ``points.ply``."""
    cfg.validate()
    rec = check_output_dir(out_dir)
    if (rec / "reconstruct.json").exists() and not overwrite:
        raise OutputExistsError(f"{rec}: holds a finished reconstruction; pass --overwrite to redo it")
    obj = open_object(root, name)
    made_from = {"object": folder_identity(obj.directory), "model_sha256": _model_sha(cfg)}
    if np.any(obj.dist != 0):
        warnings.warn(f"{obj.directory / 'Calib_Results.mat'}: kc (distortion) is not zero; PatchMatch assumes "
                      "undistorted photos and ignores it", stacklevel=2)
    V, H, W = obj.num_views, obj.height, obj.width
    timings = {}
    t0 = time.perf_counter()
    masks = [obj.mask(v) for v in range(V)]
    for v, m in enumerate(masks):
        if not m.any():
            raise LumimvsError(f"{obj.views[v].mask_path}: the mask is empty")
    fdir, mdir = rec / "features", rec / "masks"
    record = fdir / "config.json"
    if record.exists() and not overwrite:
        old = json.loads(record.read_text())
        if "made_from" not in old:
            raise LumimvsError(f"{record}: made by an older lumimvs, which did not record what the features were "
                               "made from; pass --overwrite to redo them or choose another output folder")
        check_rerun(record, old["made_from"], made_from, old.get("config"), cfg.feature_settings())
    else:
        per_view, pca, info = _feature_images(cfg, obj, masks, progress)
        info.update(config=cfg.feature_settings(), made_from=made_from)
        for v in range(V):
            fmap = np.zeros((H, W, per_view[v].shape[1]), np.float32)
            fmap[masks[v]] = per_view[v]
            with atomic_path(fdir / f"{v:02d}.npy") as tmp:
                np.save(tmp, fmap)
            write_png(mdir / f"{v:02d}.png", masks[v].astype(np.uint8) * 255)
        if pca is not None:
            pca.save(fdir / "pca.json")
        write_json_atomic(fdir / "config.json", info)
    timings["features_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    device = resolve_device(cfg.device)
    images, tmasks = load_feature_maps(rec, V, device)
    cams = [v.cam_from_object for v in obj.views]
    pm = cfg.patchmatch
    if pm.mean_sigma is None:  # the window-mean term is not measured on DiLiGenT-MV: NCC only
        pm = dataclasses.replace(pm, mean_sigma=0.0)
    if pm.depth_min is None:
        lo, hi = depth_range(obj, masks)
        pm = dataclasses.replace(pm, depth_min=lo, depth_max=hi)
    mvs_from = {**made_from, "features": cfg.feature_settings()}
    final_dir = patchmatch_views(images, tmasks, obj.K, cams, pm, rec, overwrite, progress, mvs_from)
    timings["patchmatch_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    maps = [read_maps(final_dir, f"{v:02d}") for v in range(V)]
    colours = []
    for v in range(V):
        mean = obj.photos(v, np.arange(0, 96, 8)).mean(axis=0)     # 12 lights: enough for a colour
        colours.append(mean)
    hi = float(np.percentile(np.concatenate([c[m] for c, m in zip(colours, masks)]), 99.5)) or 1.0
    colours = [np.clip(c / hi, 0, 1) ** (1 / 2.2) for c in colours]
    pts = fuse([d for d, _ in maps], [n for _, n in maps], obj.K, cams, colours, cfg.fusion)
    if len(pts) == 0:
        raise LumimvsError(f"{rec}: fusion produced no points (no view pair agreed); check the depth maps in {final_dir}")
    ply = write_points_ply(rec / "points.ply", pts.xyz, normal=pts.normal, color=pts.color, views=pts.views)
    timings["fusion_s"] = time.perf_counter() - t0
    write_json_atomic(rec / "reconstruct.json", {"root": str(Path(root).resolve()), "object": name, "points": len(pts),
                                                  "depth_range_mm": [pm.depth_min, pm.depth_max],
                                                  "timings": timings, **cfg.to_dict(), "made_from": mvs_from})
    return ply


# ------------------------------------------------------------------ evaluation
def visible_gt_samples(obj: DiligentObject, mesh, samples: np.ndarray, min_views: int = 2) -> np.ndarray:
    """``(M,)`` bool: seen unoccluded by at least ``min_views`` cameras (ray-cast depth maps of the mesh)."""
    count = np.zeros(len(samples), int)
    vv, uu = np.mgrid[0:obj.height, 0:obj.width]
    pix = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64)
    for v in range(obj.num_views):
        cam = obj.camera(v)
        o, d = cam.pixel_rays(pix)
        locs, ray_i, _ = mesh.ray.intersects_location(np.broadcast_to(o, d.shape).copy(), d, multiple_hits=False)
        depth = np.zeros(len(pix))
        depth[ray_i] = (locs @ obj.views[v].R.T + obj.views[v].t)[:, 2]
        depth = depth.reshape(obj.height, obj.width)
        uv, z = cam.project(samples)
        ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (ui >= 0) & (ui < obj.width) & (vi >= 0) & (vi < obj.height) & (z > 0)
        dz = np.full(len(samples), np.inf)
        dz[inside] = np.abs(depth[vi[inside], ui[inside]] - z[inside])
        footprint = z / cam.K[0, 0]
        count += (dz < np.maximum(0.5, 3 * footprint)).astype(int)
    return count >= min_views


EVALUATION_OUTPUTS = ("metrics.json", "errors.ply")


def evaluate(points_ply: str | Path, root: str | Path, name: str, taus=(1.0,), out_dir: str | Path | None = None,
             spacing: float | None = None, overwrite: bool = False) -> dict:
    """Metrics (fractions) of a point cloud against the object's ``mesh_Gt.ply`` at each tau (mm);
    with ``out_dir``, ``metrics.json`` and ``errors.ply`` (an earlier evaluation's are refused unless ``overwrite``)."""
    from lumimvs.evaluate.against_gt import check_outputs
    from lumimvs.evaluate.geometry import metrics_from_distances, point_distances, sample_mesh_surface, write_error_ply
    from lumimvs.io.ply import read_points_ply
    from lumimvs.io.provenance import file_sha256

    if out_dir is not None:
        check_outputs(out_dir, overwrite, EVALUATION_OUTPUTS)

    obj = open_object(root, name, check_photos=False)
    mesh = obj.mesh()
    xyz, _ = read_points_ply(points_ply)
    taus = [float(t) for t in taus]
    spacing = spacing or min(taus) / 5                   # samples well below tau apart
    surface, _ = sample_mesh_surface(mesh.vertices, mesh.faces, spacing)
    vis = visible_gt_samples(obj, mesh, surface)
    if not vis.any():
        raise LumimvsError(f"{obj.mesh_path}: no part of the mesh is seen by two cameras; do the mesh and the calibration match?")
    d_rec, d_gt = point_distances(xyz, surface, gt_visible=vis)
    m = metrics_from_distances(d_rec, d_gt, taus)
    m.update(points=str(points_ply), object=name, root=str(root), gt_visible_samples=int(vis.sum()), gt_spacing_mm=spacing)
    if out_dir is not None:
        out = Path(out_dir)
        m["made_from"] = {"points": {"path": str(points_ply), "points_sha256": file_sha256(points_ply)},
                          "object": folder_identity(obj.directory)}
        write_json_atomic(out / "metrics.json", m)
        write_error_ply(out / "errors.ply", xyz, tau=taus[0], distances=d_rec)
    return m
