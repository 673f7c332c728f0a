"""``lumimvs reconstruct``: capture -> feature maps -> PatchMatch (photometric, geometric) -> fusion.

``reconstruct_source`` is the driver of every data set: it runs on a ``lumimvs.sources.Source``, a
capture (``CaptureSource``) or a DiLiGenT-MV object (``lumimvs.datasets.reconstruct``).

Each stage writes files into the reconstruction folder and is skipped when its output exists, so
a killed reconstruction resumes where it stopped (per view for PatchMatch)::

    REC/features/NN.npy, REC/masks/NN.png        lumimvs.features.transform
    REC/mvs/photometric/{depth,normal}/NN.npy     photometric pass, per view
    REC/mvs/{depth,normal,cost,colmap,preview}/   geometric pass (the final maps), per view
    REC/points.ply                                fused points, object frame, with normals, colour, views
    REC/fusion.json                               what the points were fused from (a rerun on the same maps keeps them)
    REC/reconstruct.json                          the resolved configuration (written last)

Every record says what it was made from (``made_from``, ``lumimvs.io.provenance``): a rerun reuses
a stage's files only if they were made from the same capture, model and settings, and refuses
otherwise unless ``overwrite``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from lumimvs.capture.format import load_capture
from lumimvs.errors import LumimvsError
from lumimvs.features.maps import load_feature_maps
from lumimvs.features.registry import VIEW_INVARIANT_MEAN_SIGMA, get_method
from lumimvs.features.transform import FeatureConfig, resolve_device
from lumimvs.features.transform import run as run_features
from lumimvs.io.files import atomic_folder, check_output_dir, load_npy, write_json_atomic
from lumimvs.io.images import read_image
from lumimvs.io.ply import write_points_ply
from lumimvs.io.provenance import check_rerun, file_sha256, stats_digest
from lumimvs.mvs.fusion import FusionConfig, fuse
from lumimvs.mvs.geometry import cams_from_object
from lumimvs.mvs.maps import read_maps, write_maps
from lumimvs.mvs.patchmatch import PatchMatchConfig, run_patchmatch, select_source_views
from lumimvs.sources import Source


@dataclass
class ReconstructConfig:
    """A reconstruction: which features, and the PatchMatch and fusion options."""

    features: FeatureConfig = field(default_factory=FeatureConfig)
    """Feature maps (method, model, PCA channels, device)."""
    patchmatch: PatchMatchConfig = field(default_factory=PatchMatchConfig)
    """PatchMatch options (COLMAP's names and defaults)."""
    fusion: FusionConfig = field(default_factory=FusionConfig)
    """Fusion options (COLMAP's names and defaults)."""

    def to_dict(self) -> dict:
        return {"features": self.features.to_dict(), "patchmatch": dataclasses.asdict(self.patchmatch),
                "fusion": dataclasses.asdict(self.fusion)}


LEARNED_FEATURES_MEAN_SIGMA = VIEW_INVARIANT_MEAN_SIGMA
"""The ``mean_sigma`` the learned features (and the oracle) declare (``lumimvs.features.registry``)."""


def resolve_patchmatch(pm: PatchMatchConfig, method: str) -> PatchMatchConfig:
    """``pm`` with ``mean_sigma=None`` resolved for the feature ``method``: the window-mean term the
    method declares (``FeatureMethod.mean_sigma``: on for images that are the same in every view,
    off for photos, whose values change with the view)."""
    if pm.mean_sigma is not None:
        return pm
    return dataclasses.replace(pm, mean_sigma=get_method(method).mean_sigma)


def _colour_images(capture, rec: Path) -> list[np.ndarray]:
    """Per view an RGB image for the points' colours: the full-on photo if there is one, else the feature preview."""
    if capture.has_set("fullon"):
        imgs = [capture.photos(v, "fullon")[0] for v in range(capture.num_views)]
        hi = float(np.percentile(np.concatenate([i.reshape(-1) for i in imgs]), 99.5)) or 1.0
        return [np.clip(i / hi, 0, 1) ** (1 / 2.2) for i in imgs]
    return [read_image(rec / "features" / f"{v:02d}.png") for v in range(capture.num_views)]


#: PatchMatch options added after reconstructions were first saved: an older patchmatch.json without them had these.
_LATER_PATCHMATCH_FIELDS = {"view_selection": "hypothesis", "cost_truncation": None}


def view_inputs(rec: str | Path, num_views: int, views, device) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """``load_feature_maps`` for the ``views`` a task reads; every other view gets a zero-stride
    placeholder of the same shape (PatchMatch reads only the reference and its sources)."""
    rec, views = Path(rec), sorted(set(views))
    images, masks = load_feature_maps_of(rec, views, device)
    im0, m0 = images[views[0]], masks[views[0]]
    blank = torch.zeros((), dtype=im0.dtype, device=im0.device).expand(im0.shape)
    no_mask = torch.zeros((), dtype=torch.bool, device=m0.device).expand(m0.shape)
    return ([images.get(v, blank) for v in range(num_views)], [masks.get(v, no_mask) for v in range(num_views)])


def load_feature_maps_of(rec: Path, views, device) -> tuple[dict, dict]:
    """``load_feature_maps`` of some views, as ``{view: tensor}``."""
    images = {v: torch.from_numpy(load_npy(rec / "features" / f"{v:02d}.npy", ndim=3)).permute(2, 0, 1).contiguous()
              .to(device) for v in views}
    masks = {v: torch.from_numpy(read_image(rec / "masks" / f"{v:02d}.png") > 127).to(device) for v in views}
    return images, masks


def photometric_view(rec: str | Path, v: int, sources: list[int], K, cams, pm: PatchMatchConfig, device: str,
                     num_views: int) -> int:
    """The photometric pass of view ``v`` (a task: reads ``REC/features``, ``REC/masks``; writes
    ``REC/mvs/photometric/{depth,normal,cost}/NN.npy``); filtered only without a geometric pass."""
    images, masks = view_inputs(rec, num_views, [v, *sources], device)
    K, cams = np.array(K), [np.array(c) for c in cams]  # writable copies (Ray hands read-only arrays)
    r = run_patchmatch(images, K, cams, v, sources, pm, masks, apply_filter=pm.filter and not pm.geom_consistency)
    write_maps(Path(rec) / "mvs" / "photometric", f"{v:02d}", r.depth, r.normal, r.cost, colmap=False, previews=False)
    return v


def geometric_view(rec: str | Path, v: int, sources: list[int], K, cams, pm: PatchMatchConfig, device: str,
                   num_views: int) -> int:
    """The geometric pass of view ``v`` (a task: also reads the photometric maps of ``v`` and its
    sources; writes the final maps ``REC/mvs/{depth,normal,cost,colmap,preview}``)."""
    rec = Path(rec)
    images, masks = view_inputs(rec, num_views, [v, *sources], device)
    K, cams = np.array(K), [np.array(c) for c in cams]
    photo = {s: read_maps(rec / "mvs" / "photometric", f"{s:02d}") for s in [v, *sources]}
    depths = [torch.from_numpy(photo[s][0]).to(device) if s in photo else None for s in range(num_views)]
    init = (depths[v], torch.from_numpy(photo[v][1]).to(device))
    r = run_patchmatch(images, K, cams, v, sources, pm, masks, init=init, source_depths=depths)
    write_maps(rec / "mvs", f"{v:02d}", r.depth, r.normal, r.cost)
    return v


def patchmatch_views(images, masks, K, cams, pm: PatchMatchConfig, rec: Path, overwrite: bool = False,
                     progress: bool = True, made_from: dict | None = None, executor=None) -> Path:
    """The photometric pass over every view, then (``pm.geom_consistency``) the geometric pass,
    each view's maps written as it finishes and skipped when already there (unless ``overwrite``).
    ``made_from``: the identity of the images (``features_identity``), recorded in
    ``mvs/patchmatch.json`` with the options; maps made from others are refused.

    Each pass of a view is a task (``photometric_view``, ``geometric_view``) that reads its inputs
    from ``rec`` (``images`` and ``masks`` must be ``REC/features`` and ``REC/masks``; only their
    number and device are used here) on ``executor`` (``lumimvs.executors``; default: ``current()``,
    serial unless inside ``executors.use``); the geometric task of a view waits for the photometric
    tasks of the view and its sources.
    Returns the folder of the final maps (``REC/mvs`` or ``REC/mvs/photometric``)."""
    from lumimvs import executors

    V = len(images)
    device = images[0].device
    sources = {v: select_source_views(cams, v, pm.num_source_views, pm.min_triangulation_angle) for v in range(V)}
    photo_dir, geo_dir = rec / "mvs" / "photometric", rec / "mvs"

    def done(d: Path, v: int) -> bool:
        return not overwrite and (d / "depth" / f"{v:02d}.npy").is_file() and (d / "normal" / f"{v:02d}.npy").is_file()

    settings = rec / "mvs" / "patchmatch.json"
    if settings.exists() and not overwrite:
        old = json.loads(settings.read_text())
        old_from = old.pop("made_from", None)
        check_rerun(settings, old_from, made_from or {}, old, pm.to_dict(), ("backend", "chunk_size"),
                    later=_LATER_PATCHMATCH_FIELDS)
    else:
        if not overwrite and any(any((d / "depth").glob("*.npy")) for d in (photo_dir, geo_dir)):
            raise LumimvsError(f"{rec / 'mvs'}: depth maps without {settings.name} (made by an older lumimvs, settings "
                               "unknown); pass --overwrite to redo them or choose another output folder")
        write_json_atomic(settings, {**pm.to_dict(), "made_from": made_from or {}})
    ex = executor or executors.current()
    gpu = device.type == "cuda"
    args = lambda v: (str(rec), v, sources[v], np.asarray(K), [np.asarray(c) for c in cams], pm, str(device), V)  # noqa: E731
    photo = {v: ex.submit(photometric_view, *args(v), gpu=gpu) for v in range(V) if not done(photo_dir, v)}
    tasks = list(photo.values())
    if pm.geom_consistency:
        tasks += [ex.submit(geometric_view, *args(v), gpu=gpu, after=[photo[s] for s in [v, *sources[v]] if s in photo])
                  for v in range(V) if not done(geo_dir, v)]
    ex.gather(tasks, desc="patchmatch", progress=progress)
    return geo_dir if pm.geom_consistency else photo_dir


def features_identity(rec: Path) -> dict:
    """What the feature maps in ``rec`` were made from, and how (their ``config.json``): the
    ``made_from`` of the stages that read them."""
    doc = json.loads((rec / "features" / "config.json").read_text())
    how = {k: v for k, v in doc.get("config", doc).items() if k not in ("device", "batch", "model", "made_from")}
    return {**(doc.get("made_from") or {}), "features": how}


def with_working_volume(pm: PatchMatchConfig, rig) -> PatchMatchConfig:
    """``pm`` with the rig's working volume where ``pm`` keeps PatchMatchConfig's default one: the
    depth range of each view comes from where the rig says objects are."""
    default = PatchMatchConfig()
    if (tuple(pm.working_volume_min), tuple(pm.working_volume_max)) != (default.working_volume_min,
                                                                      default.working_volume_max):
        return pm
    lo, hi = rig.working_volume
    return dataclasses.replace(pm, working_volume_min=tuple(float(x) for x in lo),
                               working_volume_max=tuple(float(x) for x in hi))


class CaptureSource:
    """A lightstage capture as a ``lumimvs.sources.Source``: its images by the feature method of
    ``features`` (``lumimvs.features.transform``), its cameras from the rig and the turntable."""

    def __init__(self, capture, capture_dir: str | Path, features: FeatureConfig):
        self.capture, self.capture_dir, self.features = capture, capture_dir, features
        self.root, self.num_views = capture.root, capture.num_views

    def write_features(self, rec: Path, overwrite: bool, progress: bool) -> dict:
        run_features(self.features, self.capture_dir, rec, overwrite=overwrite, progress=progress)
        return features_identity(rec)

    def intrinsics(self) -> np.ndarray:
        if self.capture.rig.camera.has_distortion:
            raise LumimvsError("PatchMatch needs undistorted photos; this rig's camera has distortion (undistort first)")
        return self.capture.rig.camera.K

    def cams_from_object(self) -> list[np.ndarray]:
        return cams_from_object(self.capture)

    def patchmatch_config(self, pm: PatchMatchConfig) -> PatchMatchConfig:
        return with_working_volume(resolve_patchmatch(pm, self.features.method), self.capture.rig)

    def colour_images(self, rec: Path) -> list[np.ndarray]:
        return _colour_images(self.capture, rec)


@dataclass
class Reconstruction:
    """What ``reconstruct_source`` made, for the caller's record."""

    ply: Path
    points: int
    patchmatch: PatchMatchConfig
    """The options PatchMatch ran with (``Source.patchmatch_config`` applied)."""
    made_from: dict
    """The identity of the feature maps (``Source.write_features``)."""
    timings: dict
    """Seconds per stage: ``features_s``, ``patchmatch_s``, ``fusion_s``."""


def reconstruct_source(source: Source, pm: PatchMatchConfig, fusion: FusionConfig, rec: Path, device: str = "auto",
                       overwrite: bool = False, progress: bool = True) -> Reconstruction:
    """The one driver of every data set: ``source``'s feature maps -> PatchMatch (photometric, then
    geometric pass) -> fusion -> ``REC/points.ply``; each stage resumed or refused as its record says."""
    t0 = time.perf_counter()
    made_from = source.write_features(rec, overwrite, progress)  # REC/features, REC/masks
    V = source.num_views
    if V < 2:
        raise LumimvsError(f"{source.root}: a reconstruction needs at least two views, the capture has {V}")
    timings = {"features_s": time.perf_counter() - t0}
    t0 = time.perf_counter()
    images, masks = load_feature_maps(rec, V, resolve_device(device))
    K, cams = source.intrinsics(), source.cams_from_object()
    pm = source.patchmatch_config(pm)
    final_dir = patchmatch_views(images, masks, K, cams, pm, rec, overwrite, progress, made_from)
    timings["patchmatch_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ply, n_points = fuse_maps(source, final_dir, K, cams, fusion, rec, made_from, overwrite)
    timings["fusion_s"] = time.perf_counter() - t0
    return Reconstruction(ply, n_points, pm, made_from, timings)


def fuse_maps(source: Source, final_dir: Path, K, cams, fusion: FusionConfig, rec: Path, made_from: dict,
              overwrite: bool = False) -> tuple[Path, int]:
    """Fuse the final depth and normal maps into ``REC/points.ply``; ``(path, points)``.

    ``REC/fusion.json`` records the fusion settings, the maps' identity (names, sizes, times) and the
    cloud's SHA-256: a rerun on the same maps with the same settings keeps the cloud it finds (its
    bytes and time), so nothing downstream sees a new one."""
    V = source.num_views
    files = [final_dir / kind / f"{v:02d}.npy" for v in range(V) for kind in ("depth", "normal")]
    inputs = {"fusion": dataclasses.asdict(fusion), "made_from": made_from, "maps": stats_digest(final_dir, files)}
    ply, record = rec / "points.ply", rec / "fusion.json"
    if not overwrite and ply.is_file() and record.is_file():
        try:
            old = json.loads(record.read_text())
        except json.JSONDecodeError:
            old = None
        if isinstance(old, dict) and old.get("inputs") == json.loads(json.dumps(inputs)) \
                and old.get("points_sha256") == file_sha256(ply) and isinstance(old.get("points"), int):
            return ply, old["points"]
    maps = [read_maps(final_dir, f"{v:02d}") for v in range(V)]
    pts = fuse([d for d, _ in maps], [n for _, n in maps], K, cams, source.colour_images(rec), fusion)
    if len(pts) == 0:
        raise LumimvsError(f"{rec}: fusion produced no points (no view pair agreed); check the depth maps in {final_dir}")
    record.unlink(missing_ok=True)  # a cloud without its record is fused again
    ply = write_points_ply(ply, pts.xyz, normal=pts.normal, color=pts.color, views=pts.views)
    write_json_atomic(record, {"inputs": inputs, "points": len(pts), "points_sha256": file_sha256(ply)})
    return ply, len(pts)


def take_features(src: str | Path, rec: Path, features: FeatureConfig, capture_dir: str | Path) -> None:
    """Start ``rec`` with the feature maps of the reconstruction ``src`` (``features/``, ``masks/``),
    hard-linked where the file system allows, so that PatchMatch and fusion run again with other
    options (another seed, other sources) without recomputing the features. The maps are first
    checked in ``src`` by the feature stage's own rerun rule (same capture, same ``features``
    options), so a refused folder leaves nothing in ``rec``."""
    src = Path(src)
    if not (src / "features" / "config.json").is_file() or not (src / "masks").is_dir():
        raise LumimvsError(f"--features-from {src}: no finished feature maps there (features/config.json and masks/)")
    if src.resolve() == rec.resolve():
        raise LumimvsError(f"--features-from {src}: is the output folder itself")
    run_features(features, capture_dir, src, progress=False)  # finished there: checks, computes nothing
    mine = rec / "features" / "config.json"
    if mine.is_file() and mine.read_bytes() == (src / "features" / "config.json").read_bytes():
        return  # taken before: a rerun resumes
    if (rec / "features").exists():
        raise LumimvsError(f"{rec}: already has other feature maps; choose a fresh --out to take those of {src}")
    rec.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(rec / "masks", ignore_errors=True)  # masks without features: a stage killed before its maps

    def link_or_copy(a, b):
        try:
            os.link(a, b)
        except OSError:  # another file system, or links not allowed
            shutil.copy2(a, b)

    for name in ("masks", "features"):  # features/ last: it marks the maps taken
        with atomic_folder(rec / name) as tmp:
            shutil.copytree(src / name, tmp, copy_function=link_or_copy, dirs_exist_ok=True)


def run(cfg: ReconstructConfig, capture_dir: str | Path, out_dir: str | Path, overwrite: bool = False,
        progress: bool = True, features_from: str | Path | None = None) -> Path:
    """Reconstruct a capture into ``out_dir``; returns the path of ``points.ply``. ``features_from``:
    a reconstruction of the same capture whose feature maps to reuse (``take_features``)."""
    rec = check_output_dir(out_dir)
    cfg.features.validate()
    capture = load_capture(capture_dir)
    if features_from is not None:
        if overwrite:
            raise LumimvsError("--features-from and --overwrite: the taken feature maps would be recomputed; "
                               "choose one")
        take_features(features_from, rec, cfg.features, capture_dir)
    r = reconstruct_source(CaptureSource(capture, capture_dir, cfg.features), cfg.patchmatch, cfg.fusion, rec,
                           cfg.features.device, overwrite, progress)
    cfg = dataclasses.replace(cfg, patchmatch=r.patchmatch)
    taken = {} if features_from is None else {"features_from": str(Path(features_from).resolve())}
    write_json_atomic(rec / "reconstruct.json", {"capture": str(Path(capture.root).resolve()), "points": r.points,
                                                 **cfg.to_dict(), "made_from": r.made_from, **taken})
    return r.ply
