"""The virtual lightstage: photograph a scene under lighting patterns at every turntable view.

Per view: camera rays are cast at the object turned by the turntable (``rays.py``, trimesh +
embreex); each hit gives a surface point, its shading frame and its material; its RGB lumitexel
comes from the fast renderer, with self-shadowing by rays towards cells of neighbouring LEDs
(``shadows.py``); the photo under each pattern (``pattern_sets.py``) is the lumitexel's dot product
with the pattern; then exposure, camera noise and quantisation (``sensor.py``). The result is a
capture folder in the format real captures use (``lumimvs/capture/format.py``) plus ground truth in
``gt/`` (``ground_truth.py``). This module holds the configuration, one view's rendering and the
resumable run; the names of its parts stay importable from here.
"""

from __future__ import annotations

import dataclasses
import json
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np
from tqdm import tqdm

from lumimvs.capture.format import CAPTURE_JSON, Capture, ImageInfo, load_capture
from lumimvs.capture.ground_truth import visible_samples, write_surface_ground_truth
from lumimvs.capture.pattern_sets import build_pattern_sets
from lumimvs.capture.rays import CentreRays, ViewRender, cast_centre_rays, centre_ground_truth, ray_grid
from lumimvs.capture.scenes import DEFAULT_SCENE, Scene, load_scene
from lumimvs.capture.sensor import expose
from lumimvs.capture.shadows import intersects_any, led_cells, shadow_visibility
from lumimvs.cli_config import check_bounds
from lumimvs.cli_types import NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, POSITIVE_INT, SCALE, VIEWS, bounded
from lumimvs.errors import LumimvsError
from lumimvs.io.files import atomic_path, check_same_settings, write_text_atomic
from lumimvs.io.images import write_image, write_png
from lumimvs.render.lumitexel import render_diffuse_specular
from lumimvs.render.points import SurfacePoints
from lumimvs.rig import Rig, Turntable, load_rig, rotation_z

__all__ = [
    "DONE_MARKER", "CentreRays", "SimulateConfig", "ViewRender", "build_pattern_sets", "cast_centre_rays",
    "centre_ground_truth", "expose", "intersects_any", "led_cells", "ray_grid", "render_view", "run",
    "shadow_visibility", "visible_samples", "write_surface_ground_truth",
]

DONE_MARKER = ".complete"


@dataclass
class SimulateConfig:
    """How to photograph a scene in the virtual lightstage."""

    scene: str = DEFAULT_SCENE
    """Built-in scene name or a scene JSON file (``lumimvs/capture/scenes.py``)."""
    rig: str = "lightstage-paper"
    """Rig preset or ``rig.json``."""
    scale: float = bounded(0.125, SCALE)
    """Camera resolution scale (0.125: the 4096 x 3000 sensor at 512 x 375)."""
    views: int | None = bounded(None, VIEWS)
    """Number of turntable views (uniform); ``None`` keeps the rig's."""
    patterns: tuple[str, ...] = ("model", "fullon", "faces")
    """Pattern sets: ``model`` (pos/neg photos of the model's patterns), ``fullon``, ``faces``,
    and ``matrix`` (the ``pattern_file`` matrix, split into pos/neg like a model's)."""
    model: str | None = None
    """Model folder whose patterns the ``model`` set photographs (``None``: the shipped model)."""
    pattern_file: str | None = None
    """``.npy`` pattern matrix ``(m, L)`` for the ``matrix`` set."""
    file_type: str = bounded("png", click.Choice(["png", "tiff"]))
    """``png`` (integer, ``bit_depth``) or ``tiff`` (float32, no quantisation)."""
    bit_depth: int = 16
    """8 or 16 for PNG."""
    noise: bool = True
    """Add camera noise (shot noise from ``full_well`` electrons at full scale, plus read noise)."""
    full_well: float = bounded(20000.0, POSITIVE)
    """Electrons at the full-scale pixel value (sets the shot-noise level)."""
    read_noise: float = bounded(3.0, NON_NEGATIVE)
    """Read noise, electrons (standard deviation)."""
    shadows: bool = True
    """Self-shadowing by ray casting from each surface point towards the LEDs."""
    shadow_cell_mm: float = bounded(80.0, NON_NEGATIVE)
    """LEDs within one cube of this size share one shadow ray to their centroid; 0: one ray per LED (exact)."""
    supersample: int = bounded(2, click.IntRange(1, 16))
    """Object-edge pixels are averaged over ``supersample^2`` sub-pixel rays (1: off)."""
    supersample_all: bool = False
    """Average every object pixel over the ``supersample^2`` sub-pixel rays, not only the edge pixels:
    a camera pixel integrates its area, which matters where the shading changes within a pixel
    (sharp highlights on curved, polished surfaces). Costs ``supersample^2`` times the shading."""
    exposure_headroom: float = bounded(1.25, POSITIVE)
    """Exposure puts the brightest pixel seen in two probe views at ``1 / headroom`` of full scale."""
    seed: int = bounded(0, NON_NEGATIVE_INT)
    """Seed of the camera noise (per view, so resumed captures are identical)."""
    chunk: int = bounded(256, POSITIVE_INT)
    """Surface samples rendered at once (memory: chunk x 2 x LEDs x 4 bytes, 50 MB on the paper rig).
    Does not change the photos; 256 is the fastest measured (docs/results.md, "`lumimvs demo`")."""
    renderer: str = "lumimvs"
    """Who renders the photos: ``lumimvs`` (this module) or ``mitsuba`` (Mitsuba 3, an independent path
    tracer, ``lumimvs/capture/mitsuba_render.py``); the ground truth is ours either way."""
    spp: int = bounded(64, POSITIVE_INT)
    """``mitsuba`` only: samples per pixel."""
    max_depth: int = bounded(8, click.IntRange(min=2))
    """``mitsuba`` only: longest path (2: direct light only; more: interreflections)."""

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["patterns"] = list(self.patterns)
        return d



#: Settings added after captures were first written: a capture that does not record one had its default.
_LATER_FIELDS = {"supersample_all": False, "renderer": "lumimvs", "spp": 64, "max_depth": 8}


def render_view(scene: Scene, rig: Rig, theta: float, W_photos: np.ndarray, cfg: SimulateConfig,
                pixel_stride: int = 1) -> ViewRender:
    """Render all photos of one view (every ``pixel_stride``-th pixel, for exposure probes)."""
    if cfg.renderer != "lumimvs":
        if cfg.renderer != "mitsuba":
            raise LumimvsError(f"unknown renderer {cfg.renderer!r} (lumimvs, mitsuba)")
        from lumimvs.capture.mitsuba_render import render_view as mitsuba_view

        return mitsuba_view(scene, rig, theta, W_photos, cfg, pixel_stride)
    rays = cast_centre_rays(scene, rig, theta, pixel_stride)
    mask, depth, normal = centre_ground_truth(scene, rig, theta, rays)
    s_pix, s_pt, s_tri, s_w = _surface_samples(scene, rig, theta, rays, mask,
                                               cfg.supersample if pixel_stride == 1 else 1, cfg.supersample_all)
    n_pix, n_ph = len(rays.pixels), W_photos.shape[1]
    photos = np.zeros((n_pix, 3, n_ph), np.float32)
    if len(s_pix):
        sample_ph = _shade(scene, rig, theta, W_photos, cfg, s_pt, s_tri, s_w)
        flat = photos.reshape(n_pix, -1)
        for j in range(flat.shape[1]):  # bincount: an unbuffered scatter-add, much faster than np.add.at
            flat[:, j] = np.bincount(s_pix, weights=sample_ph[:, j], minlength=n_pix)
    return ViewRender(photos.reshape(*rays.shape, 3, n_ph), mask, depth, normal, len(s_pix))


def _surface_samples(scene: Scene, rig: Rig, theta: float, rays: CentreRays, mask: np.ndarray, ss: int,
                     supersample_all: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The surface samples a view's photos average: pixel index, point, triangle and weight of each.

    The centre ray of every pixel, except that pixels at the object's edges (every object pixel with
    ``supersample_all``) average ``ss x ss`` sub-pixel rays instead (misses count as black).
    """
    ray_i, locs, tri_i = rays.ray, rays.points, rays.tri
    s_pix, s_pt, s_tri, s_w = [ray_i], [locs], [tri_i], [np.ones(len(ray_i))]
    if ss > 1:
        pad = np.pad(mask, 1, mode="edge")
        edge = (pad[1:-1, 1:-1] != pad[:-2, 1:-1]) | (pad[1:-1, 1:-1] != pad[2:, 1:-1]) | \
               (pad[1:-1, 1:-1] != pad[1:-1, :-2]) | (pad[1:-1, 1:-1] != pad[1:-1, 2:])
        if supersample_all:
            edge |= mask
        e_idx = np.flatnonzero(edge.ravel())
        if len(e_idx):
            offs = (np.arange(ss) + 0.5) / ss - 0.5
            oy, ox = np.meshgrid(offs, offs, indexing="ij")
            sub = (rays.pixels[e_idx, None, :] + np.stack([ox.ravel(), oy.ravel()], 1)[None]).reshape(-1, 2)
            so, sd = ray_grid(rig, sub, theta)
            sl, sr, st = scene.mesh.ray.intersects_location(so, sd, multiple_hits=False)
            keep = ~np.isin(ray_i, e_idx)
            s_pix, s_pt, s_tri, s_w = [ray_i[keep]], [locs[keep]], [tri_i[keep]], [np.ones(int(keep.sum()))]
            s_pix.append(np.repeat(e_idx, ss * ss)[sr])
            s_pt.append(sl)
            s_tri.append(st)
            s_w.append(np.full(len(sr), 1.0 / ss**2))
    return tuple(np.concatenate(a) for a in (s_pix, s_pt, s_tri, s_w))


def _shade(scene: Scene, rig: Rig, theta: float, W_photos: np.ndarray, cfg: SimulateConfig, s_pt: np.ndarray,
           s_tri: np.ndarray, s_w: np.ndarray) -> np.ndarray:
    """``(n, 3 * n_photos)`` float32: each sample's RGB radiance in every photo, times its weight."""
    n_ph = W_photos.shape[1]
    sample_ph = np.empty((len(s_pt), 3 * n_ph), np.float32)
    normals, uv = scene.surface_at(s_pt, s_tri)
    mat = scene.material.evaluate(s_pt, normals, uv)
    if cfg.shadows:
        cell, centroids = led_cells(rig, cfg.shadow_cell_mm)
        targets = centroids @ rotation_z(theta)  # LED cells in the object frame at this view
    geo_n = scene.mesh.face_normals[s_tri]
    # one lumitexel buffer for every chunk: a fresh 200 MB array per chunk costs page faults
    buf = np.empty((min(cfg.chunk, len(s_pt)), 2, rig.n_leds), np.float32)
    for s in range(0, len(s_pt), cfg.chunk):
        sl = slice(s, s + cfg.chunk)
        pts = SurfacePoints(s_pt[sl], normals[sl], mat.tangent[sl], mat.rho_d[sl], mat.rho_s[sl],
                            mat.alpha_x[sl], mat.alpha_y[sl])
        vis = shadow_visibility(scene, s_pt[sl], geo_n[sl], targets) if cfg.shadows else None  # (n, cells)
        ds = render_diffuse_specular(pts, rig, theta, visibility=vis, visibility_cells=cell if cfg.shadows else None,
                                     out=buf[:len(pts)], fresnel=mat.fresnel(sl))          # (n, 2, L)
        prod = (ds.reshape(-1, rig.n_leds) @ W_photos).reshape(len(pts), 2, n_ph)
        kd = (mat.rho_d[sl] / np.pi).astype(np.float32)                  # (n, 3)
        ph = kd[:, :, None] * prod[:, None, 0] + prod[:, None, 1]         # (n, 3, n_ph)
        sample_ph[sl] = ph.reshape(len(pts), -1) * s_w[sl, None].astype(np.float32)
    return sample_ph


# ---------------------------------------------------------------------- run
def _view_files(cap: Capture, v: int, names) -> list[Path]:
    """The files a finished view ``v`` consists of: its photos, its mask, its ground truth."""
    gdir = cap.root / "gt" / "views" / f"{v:02d}"
    return ([cap.photo_path(v, n) for n in names] + [cap.view_dir(v) / "mask.png"]
            + [gdir / f for f in ("depth.npy", "normal.npy", "mask.npy")])


def _view_finished(cap: Capture, v: int, names) -> bool:
    """View ``v`` has its finished-marker and every file of it, at the size the marker records (a
    marker of an older lumimvs records none: then the files must exist)."""
    marker = cap.view_dir(v) / DONE_MARKER
    if not marker.is_file():
        return False
    try:
        sizes = json.loads(marker.read_text() or "{}").get("sizes", {})
    except (json.JSONDecodeError, AttributeError):
        return False
    for f in _view_files(cap, v, names):
        rel = str(f.relative_to(cap.root))
        if not f.is_file() or (rel in sizes and f.stat().st_size != sizes[rel]):
            return False
    return True


def _remove_views_beyond(out: Path, n: int) -> None:
    """Remove the view folders (photos and ground truth) numbered ``n`` and up: an overwritten
    capture with fewer views must not keep the old capture's extra views."""
    import shutil

    for parent in (out / "views", out / "gt" / "views"):
        if parent.is_dir():
            for d in parent.iterdir():
                if d.is_dir() and d.name.isdigit() and int(d.name) >= n:
                    shutil.rmtree(d)


def run(cfg: SimulateConfig, out: str | Path, overwrite: bool = False, progress: bool = True,
        stats: dict | None = None) -> Path:
    """Simulate a capture into ``out``; views already written are skipped unless ``overwrite``.

    ``stats``, if given, receives counts and timings (views, samples, render seconds).
    """
    from lumimvs.io.files import check_output_dir

    stats = {} if stats is None else stats
    check_bounds(cfg)  # before load_rig, which reads a scale of 0 as "no resampling"
    out = check_output_dir(out)
    rig = load_rig(cfg.rig, cfg.scale)
    if cfg.views is not None:
        rig = Rig(rig.leds, rig.camera, Turntable.uniform(cfg.views), rig.working_volume, rig.radiometric_scale, rig.name)
    if cfg.file_type == "png" and cfg.bit_depth not in (8, 16):
        raise LumimvsError(f"unsupported photo type {cfg.file_type} / {cfg.bit_depth}-bit (png 8/16 or tiff)")
    if cfg.supersample_all and cfg.supersample < 2:  # supersample >= 1: check_bounds
        raise LumimvsError(f"supersample must be >= 1, and >= 2 with supersample_all (got {cfg.supersample}): "
                           "one ray per pixel has nothing to average")
    scene = load_scene(cfg.scene, rig.working_volume)
    sets, names, W_photos = build_pattern_sets(cfg, rig)
    sim_doc = {"config": cfg.to_dict(), "scene": scene.description}

    if (out / CAPTURE_JSON).exists() and not overwrite:
        cap = load_capture(out)
        old = cap.extra.get("simulation") or {}
        check_same_settings(out / CAPTURE_JSON, old.get("config", {}), sim_doc["config"], ignore=("chunk",),
                            later=_LATER_FIELDS)
        for s in sets:  # "model" names the weights only by folder: a retrained model is other photos,
            # unless it has the same patterns (a --freeze-patterns fine-tune), whose photos are these
            meta = cap.pattern_set(s.name).meta if cap.has_set(s.name) else {}
            had = meta.get("weights_sha256")
            same = meta.get("patterns_sha256") is not None and meta["patterns_sha256"] == s.meta.get("patterns_sha256")
            if had is not None and had != s.meta.get("weights_sha256") and not same:
                raise LumimvsError(f"{out / CAPTURE_JSON}: made with other settings (its {s.name!r} photos show the "
                                   f"patterns of model weights {had[:12]}, {s.meta.get('model')} now has "
                                   f"{str(s.meta.get('weights_sha256'))[:12]}); pass --overwrite to replace it or choose another --out")
        if old.get("scene") != json.loads(json.dumps(sim_doc["scene"])):  # the same scene file, edited
            raise LumimvsError(f"{out / CAPTURE_JSON}: made with other settings (the scene's description); pass "
                               "--overwrite to replace it or choose another --out")
    else:
        # exposure per photo from two coarse probe views, fixed before any view is written
        probe = [render_view(scene, rig, rig.turntable.angles[v], W_photos, cfg, pixel_stride=4)
                 for v in sorted({0, rig.turntable.num_views // 2})]
        peak = np.max([p.photos.max(axis=(0, 1, 2)) for p in probe], axis=0)
        scales = np.where(peak > 0, peak * cfg.exposure_headroom, 1.0)
        views = [{"index": v, "theta": float(rig.turntable.angles[v]), "dir": f"views/{v:02d}",
                  "mask": f"views/{v:02d}/mask.png"} for v in range(rig.turntable.num_views)]
        info = ImageInfo(rig.camera.width, rig.camera.height, 3, 32 if cfg.file_type == "tiff" else cfg.bit_depth,
                         "linear", cfg.file_type)
        cap = Capture(out, rig, info, dict(zip(names, map(float, scales))), sets, views,
                      extra={"simulation": sim_doc})
        out.mkdir(parents=True, exist_ok=True)
        cap.save()
        if overwrite:
            for v in range(rig.turntable.num_views):
                (out / f"views/{v:02d}" / DONE_MARKER).unlink(missing_ok=True)
            _remove_views_beyond(out, rig.turntable.num_views)

    gt = out / "gt"
    gt.mkdir(exist_ok=True)
    todo = [v for v in range(rig.turntable.num_views) if not _view_finished(cap, v, names)]
    stats.update(views_rendered=len(todo), samples=0, render_seconds=0.0, n_leds=rig.n_leds, photos=len(names),
                 width=rig.camera.width, height=rig.camera.height)
    def write_view(v: int, r: ViewRender) -> None:
        rng = np.random.default_rng([cfg.seed, v])
        vdir = cap.view_dir(v)
        vdir.mkdir(parents=True, exist_ok=True)
        for k, name in enumerate(names):
            write_image(cap.photo_path(v, name), expose(r.photos[..., k], cap.photo_scale[name], cfg, rng))
        write_png(vdir / "mask.png", (r.mask * 255).astype(np.uint8))
        gdir = gt / "views" / f"{v:02d}"
        gdir.mkdir(parents=True, exist_ok=True)
        for fname, arr in (("depth.npy", r.depth), ("normal.npy", r.normal), ("mask.npy", r.mask)):
            with atomic_path(gdir / fname) as tmp:
                np.save(tmp, arr)
        sizes = {str(f.relative_to(out)): f.stat().st_size for f in _view_files(cap, v, names)}
        write_text_atomic(vdir / DONE_MARKER, json.dumps({"sizes": sizes}))  # last: a killed run redoes this view

    # a view's photos are exposed and written (mostly libpng, which releases the GIL) while the next
    # view renders; one view in flight bounds the memory (measured: docs/results.md, "`lumimvs demo`")
    with ThreadPoolExecutor(1) as writer:
        pending = None
        for v in tqdm(todo, desc=f"simulate {scene.name}", unit="view", disable=not progress):
            t0 = time.perf_counter()
            r = render_view(scene, rig, cap.theta(v), W_photos, cfg)
            stats["render_seconds"] += time.perf_counter() - t0
            stats["samples"] += r.n_samples
            if pending is not None:
                pending.result()
            pending = writer.submit(write_view, v, r)
        if pending is not None:
            pending.result()

    if overwrite or not (gt / "samples.ply").exists():
        write_surface_ground_truth(scene, rig, gt)
    return out

