"""What ``lumimvs view`` shows, gathered as plain arrays (no viewer library needed here).

A *reconstruction* (a folder with ``reconstruct.json``) gives its capture's cameras and photos,
its feature previews (``REC/features/NN.png``: the first three PCA channels), its final depth and
normal maps, ``points.ply`` and ``mesh.ply``, each where the folder has it; a *capture* (a folder
with ``capture.json``) gives cameras, photos and, when simulated, its ground-truth mesh. Where the
capture has ground truth, the cloud and the mesh are coloured by their distance to the true surface
with the colours of ``lumimvs evaluate``'s ``errors.ply`` (green 0, yellow tau, red >= 2 tau),
measured by ``lumimvs.evaluate``'s own ground truth.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lumimvs.capture.format import CAPTURE_JSON, Capture, load_capture
from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.images import read_image
from lumimvs.io.ply import read_ply
from lumimvs.mvs.geometry import cams_from_object

REC_JSON = "reconstruct.json"


@dataclass
class ViewImages:
    """The pictures of one view (``None`` where the source has none)."""

    photo: np.ndarray
    """``(H, W, 3)`` uint8 sRGB: the full-on photo, else the sum of the face photos (``export.source.colour_images``)."""
    features: np.ndarray | None = None
    """``(H, W, 3)`` uint8: the features stage's preview, its first three PCA channels."""
    depth: np.ndarray | None = None
    """``(H, W)`` float32 camera-z depth, mm, 0 = none."""
    normal: np.ndarray | None = None
    """``(H, W, 3)`` uint8: camera-frame normals as ``((nx, -ny, -nz) + 1) / 2`` (facing the camera: blue), black without depth."""


@dataclass
class Surface:
    """Points (``faces`` None) or a triangle mesh, object frame, mm, with a colour per vertex."""

    xyz: np.ndarray
    colors: np.ndarray
    faces: np.ndarray | None = None
    errors: np.ndarray | None = None
    """Distance of each vertex to the true surface (mm), when the capture has ground truth."""
    path: Path | None = None


@dataclass
class Scene:
    """Everything to show of one reconstruction or capture."""

    kind: str
    """``"reconstruction"`` or ``"capture"``."""
    root: Path
    capture: Capture
    cams: list[np.ndarray]
    """Per view the ``(4, 4)`` object -> camera transform (``mvs.geometry.cams_from_object``)."""
    views: list[ViewImages]
    points: Surface | None = None
    mesh: Surface | None = None
    tau: float = 1.0
    has_gt: bool = False
    notes: list[str] = field(default_factory=list)
    """What the source lacks (maps of a view, the mesh), for the viewer's summary."""

    @property
    def K(self) -> np.ndarray:
        return self.capture.rig.camera.K

    @property
    def size(self) -> tuple[int, int]:
        return self.capture.image.width, self.capture.image.height

    def footprint(self) -> float:
        """About one pixel's size at the object, mm (camera distance / focal length)."""
        cam = self.capture.rig.camera
        return float(np.linalg.norm(cam.center)) / float(cam.K[0, 0])


def source_kind(path: Path) -> str:
    """``"reconstruction"`` or ``"capture"``; ``LumimvsError`` naming ``path`` if it is neither."""
    if not path.exists():
        raise LumimvsError(f"{path}: no such folder")
    if not path.is_dir():
        raise LumimvsError(f"{path}: not a folder (give a reconstruction or a capture folder)")
    if (path / REC_JSON).is_file():
        return "reconstruction"
    if (path / CAPTURE_JSON).is_file():
        return "capture"
    hint = ""
    if (path / "capture" / CAPTURE_JSON).is_file():
        hint = f"; it holds a capture ({path / 'capture'}): a demo folder? view one of its method folders"
    elif (path / "features").is_dir() or (path / "mvs").is_dir():
        hint = "; it has features/ or mvs/ but no reconstruct.json: an unfinished reconstruction?"
    raise LumimvsError(f"{path}: neither a reconstruction (no {REC_JSON}) nor a capture (no {CAPTURE_JSON}){hint}")


def load_scene(path: str | Path, capture: str | Path | None = None, tau: float = 1.0) -> Scene:
    """Read a reconstruction or capture folder (``capture``: the capture a moved reconstruction was
    made from); ``tau`` (mm) is the error colour scale. Every file is checked as it is read, and a
    broken one is a ``LumimvsError`` naming it."""
    path = Path(path)
    kind = source_kind(path)
    if not (np.isfinite(tau) and tau > 0):
        raise LumimvsError(f"--tau {tau}: must be a positive number of mm")
    if kind == "capture":
        cap = load_capture(path)
    else:
        cap = load_capture(_rec_capture(path, capture))
    from lumimvs.export.source import colour_images

    scene = Scene(kind, path, cap, cams_from_object(cap), [ViewImages(p) for p in colour_images(cap)], tau=tau)
    gt = _ground_truth(cap)
    scene.has_gt = gt is not None
    if kind == "reconstruction":
        _add_reconstruction(scene, gt)
    elif gt is not None:
        scene.mesh = _mesh(cap.root / "gt" / "mesh.ply", None)
    return scene


def _rec_capture(rec: Path, capture) -> Path:
    from lumimvs.export.source import resolve_capture

    jpath = rec / REC_JSON
    try:
        cfg = json.loads(jpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(jpath, None, f"not valid JSON ({e})") from None
    if not isinstance(cfg, dict) or not isinstance(cfg.get("capture"), str):
        raise FormatError(jpath, "capture", "missing (not a reconstruction of a lightstage capture; "
                          "lumimvs view reads those)")
    return resolve_capture(rec, cfg["capture"], capture)


def _ground_truth(cap: Capture):
    """``lumimvs.evaluate``'s ground truth of a simulated capture, or ``None`` for a real one."""
    if not (cap.root / "gt").is_dir():
        return None
    from lumimvs.evaluate.against_gt import ground_truth

    return ground_truth(cap.root)


def _add_reconstruction(scene: Scene, gt) -> None:
    rec, cap = scene.root, scene.capture
    cfg = json.loads((rec / REC_JSON).read_text())
    geometric = (cfg.get("patchmatch") or {}).get("geom_consistency", True)
    maps = rec / "mvs" if geometric else rec / "mvs" / "photometric"
    H, W = cap.image.height, cap.image.width
    missing = []
    for v, im in enumerate(scene.views):
        name = f"{v:02d}"
        preview = rec / "features" / f"{name}.png"
        if preview.is_file():
            im.features = _rgb(read_image(preview, (W, H)), preview)
        d, n = maps / "depth" / f"{name}.npy", maps / "normal" / f"{name}.npy"
        if d.is_file() and n.is_file():
            im.depth = _array(d, (H, W))
            im.normal = normal_colors(_array(n, (H, W, 3)), im.depth > 0)
        else:
            missing.append(name)
    if missing:
        scene.notes.append(f"no depth / normal maps in {maps} for view(s) {', '.join(missing)}")
    if (rec / "points.ply").is_file():
        scene.points = _points(rec / "points.ply", gt, scene.tau)
    else:
        scene.notes.append(f"{rec / 'points.ply'}: none (the reconstruction has no fused cloud)")
    if (rec / "mesh.ply").is_file():
        scene.mesh = _mesh(rec / "mesh.ply", gt, scene.tau)


def normal_colors(normal: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` camera-frame unit normals -> uint8 ``((nx, -ny, -nz) + 1) / 2`` (x right, y up,
    z towards the camera: a surface facing the camera is blue), black where not ``valid``."""
    n = np.asarray(normal, np.float32) * np.array([1, -1, -1], np.float32)
    img = np.clip(np.round((n + 1) * 127.5), 0, 255).astype(np.uint8)
    img[~valid] = 0
    return img


def _rgb(img: np.ndarray, path: Path) -> np.ndarray:
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] < 3:
        raise FormatError(path, None, f"expected an 8-bit RGB preview, got {img.dtype} {img.shape}")
    return img[..., :3]


def _array(path: Path, shape: tuple) -> np.ndarray:
    from lumimvs.io.files import load_npy

    a = load_npy(path, ndim=len(shape))
    if a.shape != shape:
        raise FormatError(path, None, f"shape {a.shape}, expected {shape}")
    return np.asarray(a, np.float32)


def _points(path: Path, gt, tau: float) -> Surface:
    arr = read_ply(path)
    names = set(arr.dtype.names)
    xyz = np.stack([arr["x"], arr["y"], arr["z"]], -1).astype(np.float32)
    errors = None
    if gt is not None:
        errors, colors = _error_colors(gt, xyz, tau)
    elif {"red", "green", "blue"} <= names:
        colors = np.stack([arr["red"], arr["green"], arr["blue"]], -1).astype(np.uint8)
    else:
        colors = np.full((len(xyz), 3), 200, np.uint8)
    return Surface(xyz, colors, errors=errors, path=path)


def _mesh(path: Path, gt, tau: float = 1.0) -> Surface:
    from lumimvs.evaluate.mesh_metrics import read_mesh

    V, F = read_mesh(path)
    errors, colors = (None, np.full((len(V), 3), 180, np.uint8)) if gt is None else _error_colors(gt, V, tau)
    return Surface(V.astype(np.float32), colors, F.astype(np.uint32), errors, path)


def _error_colors(gt, xyz: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    from lumimvs.evaluate.geometry import error_colors

    d = gt.distances(np.asarray(xyz, np.float64))
    return d.astype(np.float32), error_colors(d, tau)
