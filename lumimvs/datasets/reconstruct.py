"""A DiLiGenT-MV object as a ``lumimvs.sources.Source``, and the evaluation, in the dataset's own frame
and units (mm).

``reconstruct``: the reader (``diligent_mv``) and one of two measurements make the images, and
``lumimvs.pipeline.reconstruct_source`` (the driver of ``lumimvs reconstruct`` too) runs
PatchMatch (photometric, then geometric pass) and fusion on them. The measurements (``features``:
the raw-input network + PCA; ``mean-photo``: the baseline) are ``lumimvs.datasets.measurements``.

The depth range of PatchMatch comes from the masks, not from the ground truth: the object's centre
is the point closest to the rays through the mask centroids of all views, its radius the largest
mask extent back-projected at that depth, plus 25 %.

Folder (the driver's, ``lumimvs.pipeline``)::

    REC/features/NN.npy, NN.png (preview), pca.json, REC/masks/NN.png (lumimvs.features.maps), REC/features/config.json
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
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lumimvs.cli_config import check_bounds
from lumimvs.cli_types import BATCH, PCA, bounded
from lumimvs.datasets.diligent_mv import DiligentObject, open_object
from lumimvs.datasets.measurements import MEASUREMENTS, METHODS  # noqa: F401 (METHODS: the --method choices)
from lumimvs.errors import LumimvsError
from lumimvs.features.maps import write_feature_maps
from lumimvs.io.files import OutputExistsError, check_output_dir, write_json_atomic
from lumimvs.io.provenance import check_rerun, folder_identity
from lumimvs.mvs.fusion import FusionConfig
from lumimvs.mvs.patchmatch import PatchMatchConfig
from lumimvs.pipeline import reconstruct_source


@dataclass
class DiligentReconstructConfig:
    method: str = "features"
    """A measurement of ``MEASUREMENTS``: ``features`` (needs ``model``) or ``mean-photo`` (the baseline)."""
    model: str | None = None
    """A model folder or run folder of ``lumimvs diligent train``."""
    pca_components: int = bounded(4, PCA)
    batch: int = bounded(16384, BATCH)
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
        if self.method not in MEASUREMENTS:
            raise LumimvsError(f"unknown method {self.method!r}; use one of {', '.join(MEASUREMENTS)}")
        check_bounds(self)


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


# ------------------------------------------------------------------ the source
class DiligentSource:
    """One DiLiGenT-MV object as a ``lumimvs.sources.Source``: its cameras, masks and photos through
    the reader, its images by the measurement ``cfg.method``."""

    def __init__(self, obj: DiligentObject, cfg: DiligentReconstructConfig):
        self.obj, self.cfg = obj, cfg
        self.root, self.num_views = obj.directory, obj.num_views
        self.made_from = {"object": folder_identity(obj.directory), "model_sha256": _model_sha(cfg)}
        if np.any(obj.dist != 0):
            warnings.warn(f"{obj.directory / 'Calib_Results.mat'}: kc (distortion) is not zero; PatchMatch assumes "
                          "undistorted photos and ignores it", stacklevel=3)
        self.masks = [obj.mask(v) for v in range(obj.num_views)]
        for v, m in enumerate(self.masks):
            if not m.any():
                raise LumimvsError(f"{obj.views[v].mask_path}: the mask is empty")

    def write_features(self, rec: Path, overwrite: bool, progress: bool) -> dict:
        masks, record = self.masks, rec / "features" / "config.json"
        settings = self.cfg.feature_settings()
        if record.exists() and not overwrite:
            old = json.loads(record.read_text())
            if "made_from" not in old:
                raise LumimvsError(f"{record}: made by an older lumimvs, which did not record what the features were "
                                   "made from; pass --overwrite to redo them or choose another output folder")
            check_rerun(record, old["made_from"], self.made_from, old.get("config"), settings)
        else:
            per_view, pca, info = MEASUREMENTS[self.cfg.method](self.cfg, self.obj, masks, progress)
            info.update(config=settings, made_from=self.made_from)
            write_feature_maps(rec, per_view, masks, pca)
            write_json_atomic(record, info)
        return {**self.made_from, "features": settings}

    def intrinsics(self) -> np.ndarray:
        return self.obj.K  # a distortion is warned about on opening

    def cams_from_object(self) -> list[np.ndarray]:
        return [v.cam_from_object for v in self.obj.views]

    def patchmatch_config(self, pm: PatchMatchConfig) -> PatchMatchConfig:
        if pm.mean_sigma is None:  # the window-mean term is not measured on DiLiGenT-MV: NCC only
            pm = dataclasses.replace(pm, mean_sigma=0.0)
        if pm.depth_min is None:
            lo, hi = depth_range(self.obj, self.masks)
            pm = dataclasses.replace(pm, depth_min=lo, depth_max=hi)
        return pm

    def colour_images(self, rec: Path) -> list[np.ndarray]:
        colours = [self.obj.photos(v, np.arange(0, 96, 8)).mean(axis=0)  # 12 lights: enough for a colour
                   for v in range(self.num_views)]
        hi = float(np.percentile(np.concatenate([c[m] for c, m in zip(colours, self.masks)]), 99.5)) or 1.0
        return [np.clip(c / hi, 0, 1) ** (1 / 2.2) for c in colours]


def reconstruct(cfg: DiligentReconstructConfig, root: str | Path, name: str, out_dir: str | Path,
                overwrite: bool = False, progress: bool = True) -> Path:
    """Reconstruct one object into ``out_dir``; returns the path of ``points.ply``."""
    cfg.validate()
    rec = check_output_dir(out_dir)
    if (rec / "reconstruct.json").exists() and not overwrite:
        raise OutputExistsError(f"{rec}: holds a finished reconstruction; pass --overwrite to redo it")
    source = DiligentSource(open_object(root, name), cfg)
    r = reconstruct_source(source, cfg.patchmatch, cfg.fusion, rec, cfg.device, overwrite, progress)
    write_json_atomic(rec / "reconstruct.json", {"root": str(Path(root).resolve()), "object": name, "points": r.points,
                                                  "depth_range_mm": [r.patchmatch.depth_min, r.patchmatch.depth_max],
                                                  "timings": r.timings, **cfg.to_dict(), "made_from": r.made_from})
    return r.ply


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
