"""A virtual DiLiGenT-MV: a built-in scene photographed in exactly the benchmark's on-disk layout.

The setup imitates the benchmark's (Li et al., TIP 2020): the object turns on a turntable in front
of a fixed camera; 96 directional lights are fixed to the camera, on a planar 12 x 8 grid in front
of the object (every direction within 45 degrees of the viewing axis; a small fixed jitter, like a
calibrated real board); each light has its own RGB intensity. Per view and light a 16-bit RGB PNG
is written, plus the mask, the light files, ``Calib_Results.mat`` and ``mesh_Gt.ply``
(``lumimvs.datasets.diligent_mv`` documents the layout; it reads these folders like real ones).

Rendering: the scene's mesh, shading normals and GGX material field
(``lumimvs.capture.scenes``, the ``ggx`` entry of ``lumimvs.render.brdf``) under directional lights,
``radiance_c = E_c * f(w_i, w_o) * max(0, n . w_i)`` with ``w_o`` towards the camera centre; lights
behind the surface give 0. **Cast shadows and interreflections are ignored** (the real data has
them; the built-in scenes are mostly convex). One ray per pixel through its centre (no edge
anti-aliasing). Photo value = radiance times one exposure for the whole object (set so that the
brightest pixel of two coarse probe views, every second pixel of views 1 and V/2 + 1, lands at
``1 / headroom`` of full scale; a few brighter highlights elsewhere clip, as in real photos),
optional shot + read noise, rounded to 16 bits.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from lumimvs.capture.scenes import Scene, load_scene
from lumimvs.cli_config import check_bounds
from lumimvs.cli_types import NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, bounded, finite
from lumimvs.datasets.diligent_mv import (
    CALIB_FILE,
    LIGHT_DIR_FILE,
    LIGHT_INT_FILE,
    MASK_FILE,
    MESH_FILE,
    N_LIGHTS,
    PHOTO_MAX,
    photo_name,
    ps_to_opencv,
    view_dir_name,
)
from lumimvs.errors import LumimvsError
from lumimvs.io.files import OutputExistsError, atomic_path, write_text_atomic
from lumimvs.io.images import write_png
from lumimvs.render.brdf import get_brdf
from lumimvs.rig.camera import Camera
from lumimvs.rig.turntable import Turntable, rotation_z

DEFAULT_SIZE = (612, 512)  # the benchmark's photos: width x height
DEFAULT_VIEWS = 20


@dataclass
class SynthConfig:
    """How to photograph a scene as a DiLiGenT-MV object."""

    scene: str | dict = "glossy-blob"
    """Built-in scene name, scene JSON path, or scene dict (``lumimvs.capture.scenes``)."""
    width: int = DEFAULT_SIZE[0]
    height: int = DEFAULT_SIZE[1]
    views: int = bounded(DEFAULT_VIEWS, click.IntRange(2, 99))
    """Turntable views (the benchmark: 20; fewer only for quick tests)."""
    distance_mm: float = bounded(1500.0, POSITIVE, metavar="MM")
    """Camera distance from the turntable axis (the benchmark's camera is about 1.5 m away)."""
    fill: float = bounded(0.8, finite(0, 1, min_open=True))
    """Share of the image height the object's largest extent covers."""
    noise: bool = True
    """Shot noise (``full_well`` electrons at full scale) and read noise (``read_noise`` electrons)."""
    full_well: float = bounded(20000.0, POSITIVE, metavar="E")
    """Electrons at the full-scale pixel value (sets the shot-noise level)."""
    read_noise: float = bounded(3.0, NON_NEGATIVE, metavar="E")
    """Read noise, electrons (standard deviation)."""
    seed: int = bounded(0, NON_NEGATIVE_INT)
    """Seed of the light jitter and intensities, and (per view) of the noise."""
    headroom: float = bounded(1.05, POSITIVE)
    """Exposure: the brightest probe pixel lands at ``1 / headroom`` of full scale."""

    def __post_init__(self) -> None:
        check_bounds(self)


# ------------------------------------------------------------------ setup
def light_setup(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """96 DiLiGenT-like lights: ``(96, 3)`` unit directions in the **photometric-stereo frame**
    (x right, y up, z towards the camera) and ``(96, 3)`` RGB intensities.

    A 12 x 8 planar grid 1 unit in front of the object spanning x in [-0.8, 0.8] and y in
    [-0.55, 0.55] (the corners are 44 degrees off the viewing axis), ordered row by row from the
    top left, each position jittered by up to 0.02; intensities ``U[0.7, 1.3]`` times a per-light
    colour tint ``U[0.92, 1.08]`` per channel.
    """
    rng = np.random.default_rng([seed, 0xD1])
    gx, gy = np.meshgrid(np.linspace(-0.8, 0.8, 12), np.linspace(0.55, -0.55, 8))
    pos = np.stack([gx.ravel(), gy.ravel(), np.ones(N_LIGHTS)], 1)
    pos[:, :2] += rng.uniform(-0.02, 0.02, size=(N_LIGHTS, 2))
    dirs = pos / np.linalg.norm(pos, axis=1, keepdims=True)
    inten = rng.uniform(0.7, 1.3, size=(N_LIGHTS, 1)) * rng.uniform(0.92, 1.08, size=(N_LIGHTS, 3))
    return dirs, inten


def camera_setup(scene: Scene, cfg: SynthConfig) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """``K``, the turntable angles and per view ``cam_from_object (4, 4)``.

    The camera looks horizontally at the object's bounding-box centre from ``distance_mm`` along
    -y of the world (turntable) frame; at view i the object is turned by ``2 pi i / views`` about +z,
    so ``cam_from_object_i = cam_from_world @ Rz(theta_i)``.
    """
    lo, hi = scene.mesh.bounds
    target = np.array([0.0, 0.0, (lo[2] + hi[2]) / 2])
    cfw = Camera.look_at(target + [0.0, -cfg.distance_mm, 0.0], target)
    extent = float(np.max(hi - lo))
    f = cfg.fill * cfg.height * cfg.distance_mm / extent
    K = np.array([[f, 0.0, (cfg.width - 1) / 2], [0.0, f, (cfg.height - 1) / 2], [0.0, 0.0, 1.0]])
    tt = Turntable.uniform(cfg.views)
    poses = []
    for i in range(cfg.views):
        T = cfw.copy()
        T[:3, :3] = cfw[:3, :3] @ rotation_z(tt.angles[i])
        poses.append(T)
    return K, tt.angles, poses


# ------------------------------------------------------------------ rendering
def directional_radiance(normal, tangent, wo, rho_d, rho_s, alpha_x, alpha_y, light_dirs) -> np.ndarray:
    """``(P, L, C)`` radiance of ``P`` points under unit-intensity directional lights.

    All directions are in one frame (here the OpenCV camera frame): ``normal, tangent, wo (P, 3)``
    (``wo`` towards the camera), ``light_dirs (L, 3)`` towards the lights; ``rho_d (P, C)``,
    ``rho_s, alpha_x, alpha_y (P,)``. ``f(w_i, w_o) max(0, n . w_i)``; 0 for lights behind the surface
    and for surfaces facing away from the camera (the BRDF is 0 there).
    """
    bit = np.cross(normal, tangent)
    frame = np.stack([tangent, bit, normal], 1)                       # (P, 3, 3): rows = local axes
    wi = np.einsum("pij,lj->pli", frame, light_dirs)                  # (P, L, 3) local
    wo_l = np.einsum("pij,pj->pi", frame, wo)[:, None, :]             # (P, 1, 3)
    wo_l = np.broadcast_to(wo_l, wi.shape)
    lobe = {"rho_d": 0.0, "rho_s": rho_s[:, None], "alpha_x": alpha_x[:, None], "alpha_y": alpha_y[:, None]}
    spec = get_brdf("ggx").eval(wi, wo_l, lobe)                       # (P, L)
    cos_i = wi[..., 2]
    valid = (cos_i > 0) & (wo_l[..., 2] > 0)
    cos = np.where(valid, cos_i, 0.0)
    diffuse = np.where(valid, 1.0, 0.0)[..., None] * (rho_d[:, None, :] / np.pi)       # (P, L, C)
    return (diffuse + spec[..., None]) * cos[..., None]


@dataclass
class _ViewHits:
    pixel: np.ndarray      # (P,) flat pixel index
    radiance: np.ndarray   # (P, L, 3) under unit lights


def _render_view(scene: Scene, K: np.ndarray, cam_from_object: np.ndarray, width: int, height: int,
                 light_dirs_cv: np.ndarray, stride: int = 1, chunk: int = 4096) -> tuple[_ViewHits, int, int]:
    cam = Camera(width, height, K, cam_from_object)
    vv, uu = np.mgrid[0:height:stride, 0:width:stride]
    pix = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64)
    o, d = cam.pixel_rays(pix)                                        # object frame (the camera's world)
    origins = np.broadcast_to(o, d.shape).copy()
    locs, ray_i, tri_i = scene.mesh.ray.intersects_location(origins, d, multiple_hits=False)
    if len(ray_i) == 0:
        return _ViewHits(np.zeros(0, int), np.zeros((0, len(light_dirs_cv), 3))), vv.shape[0], vv.shape[1]
    normals, uv = scene.surface_at(locs, tri_i)
    mat = scene.material.evaluate(locs, normals, uv)
    R, t = cam_from_object[:3, :3], cam_from_object[:3, 3]
    p_c = locs @ R.T + t
    wo = -p_c / np.linalg.norm(p_c, axis=1, keepdims=True)
    n_c, t_c = normals @ R.T, mat.tangent @ R.T
    rad = np.empty((len(locs), len(light_dirs_cv), 3), np.float32)
    for s in range(0, len(locs), chunk):  # chunks bound the (chunk, L, 3) float64 temporaries
        sl = slice(s, s + chunk)
        rad[sl] = directional_radiance(n_c[sl], t_c[sl], wo[sl], mat.rho_d[sl], mat.rho_s[sl], mat.alpha_x[sl],
                                       mat.alpha_y[sl], light_dirs_cv)
    return _ViewHits(ray_i, rad), vv.shape[0], vv.shape[1]


def _expose(values: np.ndarray, cfg: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """Values in units of full scale -> uint16 (noise, clipping at full scale, rounding)."""
    v = values
    if cfg.noise:
        e = np.maximum(v, 0) * cfg.full_well
        v = (e + rng.normal(size=e.shape) * np.sqrt(e + cfg.read_noise ** 2)) / cfg.full_well
    return np.round(np.clip(v, 0, 1) * PHOTO_MAX).astype(np.uint16)


def _fmt_rows(a: np.ndarray) -> str:
    # %.17g round-trips float64 exactly, so the reader gets back the very numbers rendered with
    return "".join(" ".join(f"{x:.17g}" for x in row) + "\n" for row in a)


def write_object(out_root: str | Path, name: str, cfg: SynthConfig | None = None, overwrite: bool = False,
                 progress: bool = True, stats: dict | None = None) -> Path:
    """Render ``cfg.scene`` into ``out_root/mvpmsData/<name>PNG`` in the DiLiGenT-MV layout.

    The object folder is assembled in a hidden temporary folder next to it and renamed into place
    when complete, so an interrupted run never leaves a folder that reads as a finished object.
    Refuses an existing object folder unless ``overwrite``. ``stats`` receives timings.
    """
    cfg = cfg if cfg is not None else SynthConfig()
    import scipy.io
    from tqdm import tqdm

    stats = {} if stats is None else stats
    if not name or any(c in name for c in "/\\") or name.startswith("."):
        raise LumimvsError(f"{name!r}: not a usable object name")
    if cfg.width < 8 or cfg.height < 8 or cfg.views < 2:
        raise LumimvsError(f"size {cfg.width} x {cfg.height} with {cfg.views} views: need at least 8 x 8 and 2 views")
    if cfg.views > 99:
        raise LumimvsError("at most 99 views (folders are view_01 .. view_99)")
    base = Path(out_root) / "mvpmsData"
    final = base / f"{name}PNG"
    if final.exists() and not overwrite:
        raise OutputExistsError(f"{final}: exists; pass --overwrite to replace it")
    scene = load_scene(cfg.scene)
    K, angles, poses = camera_setup(scene, cfg)
    dirs_ps, inten = light_setup(cfg.seed)
    dirs_cv = ps_to_opencv(dirs_ps)

    t0 = time.perf_counter()
    # one exposure for all photos, fixed before any is written: from two coarse probe views
    peak = 0.0
    for v in sorted({0, cfg.views // 2}):
        hits, _, _ = _render_view(scene, K, poses[v], cfg.width, cfg.height, dirs_cv, stride=2)
        if len(hits.pixel):
            peak = max(peak, float((hits.radiance * inten[None]).max()))
    gain = 1.0 / (peak * cfg.headroom) if peak > 0 else 1.0

    base.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}PNG.", suffix=".partial", dir=base))
    try:
        for v in tqdm(range(cfg.views), desc=f"diligent synth {name}", unit="view", disable=not progress):
            hits, h, w = _render_view(scene, K, poses[v], cfg.width, cfg.height, dirs_cv)
            vdir = tmp / view_dir_name(v)
            vdir.mkdir()
            rng = np.random.default_rng([cfg.seed, v])
            mask = np.zeros(h * w, np.uint8)
            mask[hits.pixel] = 255
            write_png(vdir / MASK_FILE, mask.reshape(h, w))
            for k in range(N_LIGHTS):
                img = np.zeros((h * w, 3))
                img[hits.pixel] = hits.radiance[:, k, :] * inten[k] * gain
                write_png(vdir / photo_name(k), _expose(img, cfg, rng).reshape(h, w, 3))
            write_text_atomic(vdir / LIGHT_DIR_FILE, _fmt_rows(dirs_ps))
            write_text_atomic(vdir / LIGHT_INT_FILE, _fmt_rows(inten))
        with atomic_path(tmp / MESH_FILE) as p:
            scene.mesh.export(p, file_type="ply")
        calib = {"KK": K, "kc": np.zeros((5, 1))}
        for v, T in enumerate(poses):
            calib[f"Rc_{v + 1}"] = T[:3, :3]
            calib[f"Tc_{v + 1}"] = T[:3, 3].reshape(3, 1)  # Bouguet's toolbox stores column vectors
        with atomic_path(tmp / CALIB_FILE) as p:
            scipy.io.savemat(str(p), calib)
        if final.exists():
            shutil.rmtree(final)
        tmp.rename(final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    stats.update(seconds=time.perf_counter() - t0, views=cfg.views, width=cfg.width, height=cfg.height,
                 scene=scene.name, exposure_gain=gain, angles=angles.tolist())
    return final
