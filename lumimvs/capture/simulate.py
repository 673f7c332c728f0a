"""The virtual lightstage: photograph a scene under lighting patterns at every turntable view.

Per view: camera rays are cast at the object turned by the turntable (trimesh + embreex); each hit
gives a surface point, its shading frame and its material; its RGB lumitexel comes from the fast
renderer, with self-shadowing by rays towards blocks of neighbouring LEDs; the photo under each
pattern is the lumitexel's dot product with the pattern; then exposure, camera noise (shot + read)
and quantisation. The result is a capture folder in the format real captures use
(``lumimvs/capture/format.py``) plus ground truth in ``gt/``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from tqdm import tqdm

from lumimvs.capture.format import CAPTURE_JSON, Capture, ImageInfo, PatternSet, load_capture
from lumimvs.capture.scenes import DEFAULT_SCENE, Scene, load_scene
from lumimvs.errors import LumimvsError
from lumimvs.io.files import atomic_path, check_same_settings, write_text_atomic
from lumimvs.io.images import write_image, write_png
from lumimvs.render.lumitexel import render_diffuse_specular
from lumimvs.render.points import SurfacePoints
from lumimvs.rig import FACES, BoxLayout, Rig, Turntable, load_rig, rotation_z

DONE_MARKER = ".complete"


@dataclass
class SimulateConfig:
    """How to photograph a scene in the virtual lightstage."""

    scene: str = DEFAULT_SCENE
    """Built-in scene name or a scene JSON file (``lumimvs/capture/scenes.py``)."""
    rig: str = "lightstage-paper"
    """Rig preset or ``rig.json``."""
    scale: float = 0.125
    """Camera resolution scale (0.125: the 4096 x 3000 sensor at 512 x 375)."""
    views: int | None = None
    """Number of turntable views (uniform); ``None`` keeps the rig's."""
    patterns: tuple[str, ...] = ("model", "fullon", "faces")
    """Pattern sets: ``model`` (pos/neg photos of the model's patterns), ``fullon``, ``faces``,
    and ``matrix`` (the ``pattern_file`` matrix, split into pos/neg like a model's)."""
    model: str | None = None
    """Model folder whose patterns the ``model`` set photographs (``None``: the shipped model)."""
    pattern_file: str | None = None
    """``.npy`` pattern matrix ``(m, L)`` for the ``matrix`` set."""
    file_type: str = "png"
    """``png`` (integer, ``bit_depth``) or ``tiff`` (float32, no quantisation)."""
    bit_depth: int = 16
    """8 or 16 for PNG."""
    noise: bool = True
    """Add camera noise (shot noise from ``full_well`` electrons at full scale, plus read noise)."""
    full_well: float = 20000.0
    """Electrons at the full-scale pixel value (sets the shot-noise level)."""
    read_noise: float = 3.0
    """Read noise, electrons (standard deviation)."""
    shadows: bool = True
    """Self-shadowing by ray casting from each surface point towards the LEDs."""
    shadow_cell_mm: float = 80.0
    """LEDs within one cube of this size share one shadow ray to their centroid; 0: one ray per LED (exact)."""
    supersample: int = 2
    """Object-edge pixels are averaged over ``supersample^2`` sub-pixel rays (1: off)."""
    supersample_all: bool = False
    """Average every object pixel over the ``supersample^2`` sub-pixel rays, not only the edge pixels:
    a camera pixel integrates its area, which matters where the shading changes within a pixel
    (sharp highlights on curved, polished surfaces). Costs ``supersample^2`` times the shading."""
    exposure_headroom: float = 1.25
    """Exposure puts the brightest pixel seen in two probe views at ``1 / headroom`` of full scale."""
    seed: int = 0
    """Seed of the camera noise (per view, so resumed captures are identical)."""
    chunk: int = 256
    """Surface samples rendered at once (memory: chunk x 2 x LEDs x 4 bytes, 50 MB on the paper rig).
    Does not change the photos. One view of the demo capture on one thread: 4.6 s at 256, 4.9 s at
    128, 5.2 s at 512, 6.0 s at 1024 (the buffer no longer fits the caches the pattern product reads)."""
    renderer: str = "lumimvs"
    """Who renders the photos: ``lumimvs`` (this module) or ``mitsuba`` (Mitsuba 3, an independent path
    tracer, ``lumimvs/capture/mitsuba_render.py``); the ground truth is ours either way."""
    spp: int = 64
    """``mitsuba`` only: samples per pixel."""
    max_depth: int = 8
    """``mitsuba`` only: longest path (2: direct light only; more: interreflections)."""

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["patterns"] = list(self.patterns)
        return d


# ----------------------------------------------------------------- patterns
def _model_patterns(model_dir: str | None, rig: Rig) -> tuple[np.ndarray, dict]:
    from lumimvs.model.network import load_model, read_model_card, resolve_model_dir

    model_dir = resolve_model_dir(model_dir)
    net = load_model(model_dir, rig=rig)
    card = read_model_card(model_dir)
    W = net.pattern_matrix().detach().cpu().numpy().astype(np.float64)
    meta = {"model": str(model_dir), "weights_sha256": card.get("weights_sha256"),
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


def build_pattern_sets(cfg: SimulateConfig, rig: Rig) -> tuple[list[PatternSet], list[str], np.ndarray]:
    """Pattern sets, photo names and the ``(L, n_photos)`` LED-value matrix of all photos."""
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


# ------------------------------------------------------------------ shadows
def led_cells(rig: Rig, cell_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Group LEDs into cubic cells: ``(L,)`` cell index of each LED and ``(n_cells, 3)`` centroids."""
    if cell_mm <= 0:
        return np.arange(rig.n_leds), rig.leds.positions.copy()
    key = np.floor(rig.leds.positions / cell_mm).astype(np.int64)
    _, cell, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    cell = cell.reshape(-1)
    centroids = np.zeros((len(counts), 3))
    np.add.at(centroids, cell, rig.leds.positions)
    return cell, centroids / counts[:, None]


def _intersects_any(ray, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """``ray.intersects_any`` split over the numba threads: Embree releases the GIL (2 M rays: 1.25 s
    on one thread, 0.52 s on two)."""
    import numba

    k = min(numba.get_num_threads(), max(1, len(origins) // 10_000))
    if k <= 1:
        return ray.intersects_any(origins, directions)
    with ThreadPoolExecutor(k) as ex:
        hits = ex.map(ray.intersects_any, np.array_split(origins, k), np.array_split(directions, k))
        return np.concatenate(list(hits))


def shadow_visibility(scene: Scene, points: np.ndarray, geo_normals: np.ndarray, targets: np.ndarray,
                      max_rays: int = 2_000_000) -> np.ndarray:
    """``(P, T)`` float32: 1 where the segment from each object-frame point to each target is free.

    Targets below a point's geometric tangent plane are 0 (the surface itself blocks them).
    """
    P, T = len(points), len(targets)
    vis = np.zeros((P, T), dtype=np.float32)
    # the offset off the surface scales with each point's own coordinates, so it does not depend on the chunk
    origins = points + 1e-3 * geo_normals * np.maximum(1.0, np.abs(points).max(axis=1, keepdims=True))
    step = max(1, max_rays // max(T, 1))
    for s in range(0, P, step):
        o = origins[s:s + step]
        d = targets[None] - o[:, None]
        d /= np.linalg.norm(d, axis=2, keepdims=True)
        up = np.einsum("ptk,pk->pt", d, geo_normals[s:s + step]) > 0
        idx = np.flatnonzero(up)
        if len(idx):
            ro = np.repeat(o, T, axis=0)[idx]
            rd = d.reshape(-1, 3)[idx]
            # the object lies inside the LED box, so any hit along the ray is between point and LED
            blocked = _intersects_any(scene.mesh.ray, ro, rd)
            block = vis[s:s + step].reshape(-1)
            block[idx] = (~blocked).astype(np.float32)
            vis[s:s + step] = block.reshape(-1, T)
    return vis


# -------------------------------------------------------------------- views
@dataclass
class ViewRender:
    """Radiance photos and ground truth of one view (before exposure and noise)."""

    photos: np.ndarray   # (H, W, 3, n_photos) float32 radiance
    mask: np.ndarray     # (H, W) bool: the centre ray hits the object
    depth: np.ndarray    # (H, W) float32 camera-z depth, mm (0 outside the mask)
    normal: np.ndarray   # (H, W, 3) float32 object-frame shading normal
    n_samples: int = 0   # surface samples shaded (centre rays + edge sub-pixel rays)


def _ray_grid(rig: Rig, pixels: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """Object-frame origins and directions of rays through pixel coordinates ``(N, 2)``."""
    o, d = rig.camera.pixel_rays(pixels)
    R = rotation_z(theta)
    return np.broadcast_to(R.T @ o, d.shape).copy(), d @ R  # R^T applied to row vectors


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
    H, Wd = rig.camera.height, rig.camera.width
    vv, uu = np.mgrid[0:H:pixel_stride, 0:Wd:pixel_stride]
    pix = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64)
    o, d = _ray_grid(rig, pix, theta)
    locs, ray_i, tri_i = scene.mesh.ray.intersects_location(o, d, multiple_hits=False)
    hit = np.zeros(len(pix), bool)
    hit[ray_i] = True
    n_ph = W_photos.shape[1]
    gh, gw = uu.shape
    mask = hit.reshape(gh, gw)
    depth = np.zeros(len(pix), np.float32)
    normal = np.zeros((len(pix), 3), np.float32)

    # samples: the centre ray of every pixel, plus sub-pixel rays at object edges
    s_pix, s_pt, s_tri, s_w = [ray_i], [locs], [tri_i], [np.ones(len(ray_i))]
    ss = cfg.supersample if pixel_stride == 1 else 1
    if ss > 1:
        edge = mask.copy()
        pad = np.pad(mask, 1, mode="edge")
        edge = (pad[1:-1, 1:-1] != pad[:-2, 1:-1]) | (pad[1:-1, 1:-1] != pad[2:, 1:-1]) | \
               (pad[1:-1, 1:-1] != pad[1:-1, :-2]) | (pad[1:-1, 1:-1] != pad[1:-1, 2:])
        if cfg.supersample_all:
            edge |= mask
        e_idx = np.flatnonzero(edge.ravel())
        if len(e_idx):
            offs = (np.arange(ss) + 0.5) / ss - 0.5
            oy, ox = np.meshgrid(offs, offs, indexing="ij")
            sub = (pix[e_idx, None, :] + np.stack([ox.ravel(), oy.ravel()], 1)[None]).reshape(-1, 2)
            so, sd = _ray_grid(rig, sub, theta)
            sl, sr, st = scene.mesh.ray.intersects_location(so, sd, multiple_hits=False)
            # edge pixels: drop their centre sample, use the sub-samples (misses count as black)
            keep = ~np.isin(ray_i, e_idx)
            s_pix, s_pt, s_tri, s_w = [ray_i[keep]], [locs[keep]], [tri_i[keep]], [np.ones(int(keep.sum()))]
            s_pix.append(np.repeat(e_idx, ss * ss)[sr])
            s_pt.append(sl)
            s_tri.append(st)
            s_w.append(np.full(len(sr), 1.0 / ss**2))
    s_pix, s_pt, s_tri, s_w = (np.concatenate(a) for a in (s_pix, s_pt, s_tri, s_w))

    # ground truth from the centre rays
    n_c, _ = scene.surface_at(locs, tri_i)
    x_world = locs @ rotation_z(theta).T
    depth[ray_i] = (x_world @ rig.camera.cam_from_world[:3, :3].T + rig.camera.cam_from_world[:3, 3])[:, 2]
    normal[ray_i] = n_c

    photos = np.zeros((len(pix), 3, n_ph), np.float32)
    if len(s_pix):
        sample_ph = np.empty((len(s_pix), 3 * n_ph), np.float32)
        normals, uv = scene.surface_at(s_pt, s_tri)
        mat = scene.material.evaluate(s_pt, normals, uv)
        if cfg.shadows:
            cell, centroids = led_cells(rig, cfg.shadow_cell_mm)
            targets = centroids @ rotation_z(theta)  # LED cells in the object frame at this view
        geo_n = scene.mesh.face_normals[s_tri]
        # one lumitexel buffer for every chunk: a fresh 200 MB array per chunk costs page faults
        buf = np.empty((min(cfg.chunk, len(s_pix)), 2, rig.n_leds), np.float32)
        for s in range(0, len(s_pix), cfg.chunk):
            sl = slice(s, s + cfg.chunk)
            pts = SurfacePoints(s_pt[sl], normals[sl], mat.tangent[sl], mat.rho_d[sl], mat.rho_s[sl],
                                mat.alpha_x[sl], mat.alpha_y[sl])
            vis = shadow_visibility(scene, s_pt[sl], geo_n[sl], targets) if cfg.shadows else None  # (n, cells)
            ds = render_diffuse_specular(pts, rig, theta, visibility=vis, visibility_cells=cell if cfg.shadows else None,
                                         out=buf[:len(pts)])                                  # (n, 2, L)
            prod = (ds.reshape(-1, rig.n_leds) @ W_photos).reshape(len(pts), 2, n_ph)
            kd = (mat.rho_d[sl] / np.pi).astype(np.float32)                  # (n, 3)
            ph = kd[:, :, None] * prod[:, None, 0] + prod[:, None, 1]         # (n, 3, n_ph)
            sample_ph[sl] = ph.reshape(len(pts), -1) * s_w[sl, None].astype(np.float32)
        flat = photos.reshape(len(pix), -1)
        for j in range(flat.shape[1]):  # bincount: an unbuffered scatter-add, much faster than np.add.at
            flat[:, j] = np.bincount(s_pix, weights=sample_ph[:, j], minlength=len(pix))
    return ViewRender(photos.reshape(gh, gw, 3, n_ph), mask, depth.reshape(gh, gw), normal.reshape(gh, gw, 3),
                      len(s_pix))


def _expose(radiance: np.ndarray, scale: float, cfg: SimulateConfig, rng: np.random.Generator) -> np.ndarray:
    """Radiance ``(H, W, 3)`` -> stored pixel values (uint8/uint16 PNG or float32 TIFF)."""
    v = radiance / np.float32(scale)
    if cfg.noise:
        e = np.maximum(v, 0) * cfg.full_well
        e = e + rng.normal(size=e.shape) * np.sqrt(e + cfg.read_noise**2)
        v = (e / cfg.full_well).astype(np.float32)
    if cfg.file_type == "tiff":
        return np.maximum(v, 0).astype(np.float32)
    vmax = 2**cfg.bit_depth - 1
    dtype = np.uint16 if cfg.bit_depth == 16 else np.uint8
    return np.round(np.clip(v, 0, 1) * vmax).astype(dtype)


def _visible_samples(scene: Scene, rig: Rig, depths: dict[int, np.ndarray], spacing_mm: float) -> np.ndarray:
    """Dense surface samples (object frame) seen, unoccluded, by at least two views."""
    area = float(scene.mesh.area)
    n = int(min(2_000_000, area / spacing_mm**2))
    quiet = logging.getLogger("trimesh")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # it warns when the even sampling returns fewer points than asked: expected
    try:
        pts, _ = trimesh.sample.sample_surface_even(scene.mesh, n, radius=spacing_mm * 0.7, seed=0)
    finally:
        quiet.setLevel(level)
    count = np.zeros(len(pts), int)
    cam = rig.camera
    for v, depth in depths.items():
        R = rotation_z(rig.turntable.angles[v])
        uv, z = cam.project(pts @ R.T)
        ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (ui >= 0) & (ui < cam.width) & (vi >= 0) & (vi < cam.height) & (z > 0)
        dz = np.full(len(pts), np.inf)
        dz[inside] = np.abs(depth[vi[inside], ui[inside]] - z[inside])
        # visible: the depth map at its pixel is this surface (within a pixel footprint or two)
        footprint = z / cam.K[0, 0]
        count += (dz < np.maximum(0.5, 3 * footprint)).astype(int)
    return pts[count >= 2]


def _write_ply_points(path: Path, pts: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        trimesh.PointCloud(pts).export(tmp, file_type="ply")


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
    from lumimvs.cli_types import SCALE, VIEWS, check_number
    from lumimvs.io.files import check_output_dir

    stats = {} if stats is None else stats
    check_number("SimulateConfig", "scale", cfg.scale, SCALE)  # load_rig reads 0 as "no resampling"
    check_number("SimulateConfig", "views", cfg.views, VIEWS, optional=True)
    out = check_output_dir(out)
    rig = load_rig(cfg.rig, cfg.scale)
    if cfg.views is not None:
        rig = Rig(rig.leds, rig.camera, Turntable.uniform(cfg.views), rig.working_volume, rig.radiometric_scale, rig.name)
    if cfg.file_type not in ("png", "tiff") or (cfg.file_type == "png" and cfg.bit_depth not in (8, 16)):
        raise LumimvsError(f"unsupported photo type {cfg.file_type} / {cfg.bit_depth}-bit (png 8/16 or tiff)")
    if cfg.supersample < 1 or (cfg.supersample_all and cfg.supersample < 2):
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
        for s in sets:  # "model" names the weights only by folder: a retrained model is other photos
            had = cap.pattern_set(s.name).meta.get("weights_sha256") if cap.has_set(s.name) else None
            if had is not None and had != s.meta.get("weights_sha256"):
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
            write_image(cap.photo_path(v, name), _expose(r.photos[..., k], cap.photo_scale[name], cfg, rng))
        write_png(vdir / "mask.png", (r.mask * 255).astype(np.uint8))
        gdir = gt / "views" / f"{v:02d}"
        gdir.mkdir(parents=True, exist_ok=True)
        for fname, arr in (("depth.npy", r.depth), ("normal.npy", r.normal), ("mask.npy", r.mask)):
            with atomic_path(gdir / fname) as tmp:
                np.save(tmp, arr)
        sizes = {str(f.relative_to(out)): f.stat().st_size for f in _view_files(cap, v, names)}
        write_text_atomic(vdir / DONE_MARKER, json.dumps({"sizes": sizes}))  # last: a killed run redoes this view

    # a view's photos are exposed and written (~1 s, mostly libpng, which releases the GIL) while the
    # next view renders; one view in flight bounds the memory. Measured on 4 views, alternating
    # runs: 33.5 and 31.9 s against 34.4 and 34.5 s written in turn.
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
        with atomic_path(gt / "mesh.ply") as tmp:
            scene.mesh.export(tmp, file_type="ply")
        depths = {v: np.load(gt / "views" / f"{v:02d}" / "depth.npy") for v in range(rig.turntable.num_views)}
        footprint = float(np.linalg.norm(rig.camera.center) / rig.camera.K[0, 0])
        _write_ply_points(gt / "samples.ply", _visible_samples(scene, rig, depths, max(0.2, footprint / 2)))
    return out
