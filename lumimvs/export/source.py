"""What the exports read: a finished reconstruction folder (``REC``) and its capture."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lumimvs.capture.format import Capture, load_capture
from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.images import read_image
from lumimvs.io.ply import read_ply
from lumimvs.mvs.geometry import cams_from_object


def check_undistorted(capture: Capture) -> None:
    if capture.rig.camera.has_distortion:
        raise LumimvsError(f"{capture.root}: the rig's camera has lens distortion; the exports write pinhole cameras "
                           "and lumimvs does not undistort photos (undistort the capture first)")


@dataclass
class Points:
    """The fused cloud of ``REC/points.ply`` (object frame, mm)."""

    xyz: np.ndarray
    normal: np.ndarray
    color: np.ndarray
    views: np.ndarray


@dataclass
class Reconstruction:
    """A finished ``lumimvs reconstruct`` folder with its capture."""

    root: Path
    capture: Capture
    config: dict
    maps_dir: Path
    map_kind: str
    """``"geometric"`` (``REC/mvs``) or ``"photometric"`` (``REC/mvs/photometric``, ``--no-geom``)."""

    @property
    def num_views(self) -> int:
        return self.capture.num_views

    @property
    def K(self) -> np.ndarray:
        return self.capture.rig.camera.K

    @property
    def cams(self) -> list[np.ndarray]:
        return cams_from_object(self.capture)

    def depth(self, v: int) -> np.ndarray:
        """``(H, W)`` float32 camera-z depth (mm, 0 = none), exactly as stored."""
        return _load(self.maps_dir / "depth" / f"{v:02d}.npy", (self.capture.image.height, self.capture.image.width))

    def normal(self, v: int) -> np.ndarray:
        """``(3, H, W)`` float32 unit normals, camera frame, exactly as stored."""
        n = _load(self.maps_dir / "normal" / f"{v:02d}.npy", (self.capture.image.height, self.capture.image.width, 3))
        return np.ascontiguousarray(np.moveaxis(n, -1, 0))

    def mask(self, v: int) -> np.ndarray:
        path = self.root / "masks" / f"{v:02d}.png"
        m = read_image(path)
        if m.shape != (self.capture.image.height, self.capture.image.width):
            raise FormatError(path, None, f"mask of shape {m.shape}, expected {(self.capture.image.height, self.capture.image.width)}")
        return m > 127

    def points(self) -> Points:
        path = self.root / "points.ply"
        arr = read_ply(path)
        names = set(arr.dtype.names)
        need = {"x", "y", "z", "nx", "ny", "nz"}
        if not need <= names:
            raise FormatError(path, "element vertex", f"needs {sorted(need)} (a lumimvs points.ply has normals)")
        xyz = np.stack([arr["x"], arr["y"], arr["z"]], -1).astype(np.float64)
        nrm = np.stack([arr["nx"], arr["ny"], arr["nz"]], -1).astype(np.float64)
        col = (np.stack([arr["red"], arr["green"], arr["blue"]], -1).astype(np.uint8) if {"red", "green", "blue"} <= names
               else np.full((len(xyz), 3), 200, np.uint8))
        views = arr["views"].astype(np.int64) if "views" in names else np.zeros(len(xyz), np.int64)
        return Points(xyz, nrm, col, views)


def _load(path: Path, shape: tuple) -> np.ndarray:
    if not path.is_file():
        raise FormatError(path, None, "no such file (the reconstruction is not finished?)")
    try:
        a = np.load(path)
    except (ValueError, OSError, EOFError) as e:
        raise FormatError(path, None, f"not a readable .npy file ({e})") from None
    if a.shape != shape:
        raise FormatError(path, None, f"shape {a.shape}, expected {shape}")
    return a


def resolve_capture(rec: Path, recorded: str, capture: str | Path | None) -> Path:
    """The capture folder of ``rec``: ``capture`` if given, else the one ``reconstruct.json``
    names (as given at reconstruction time: relative to the working directory then, so also
    tried relative to ``REC`` and its parent)."""
    if capture is not None:
        return Path(capture)
    c = Path(recorded)
    tries = [c] if c.is_absolute() else [c, rec / c, rec.parent / c]
    for t in tries:
        if (t / "capture.json").is_file():
            return t
    raise FormatError(rec / "reconstruct.json", "capture", f"the capture {recorded!r} is not found (looked in "
                      f"{', '.join(str(t) for t in tries)}); pass --capture CAPTURE")


def load_reconstruction(rec: str | Path, capture: str | Path | None = None) -> Reconstruction:
    """Check ``REC`` (``reconstruct.json``, ``points.ply``, the final depth and normal maps of
    every view) and load its capture; raises ``FormatError`` naming the first missing file."""
    rec = Path(rec)
    if not rec.is_dir():
        raise LumimvsError(f"{rec}: no such reconstruction folder")
    jpath = rec / "reconstruct.json"
    if not jpath.is_file():
        raise FormatError(jpath, None, "no such file (not a finished reconstruction: run lumimvs reconstruct)")
    try:
        cfg = json.loads(jpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(jpath, None, f"not valid JSON ({e})") from None
    if not isinstance(cfg, dict) or not isinstance(cfg.get("capture"), str):
        raise FormatError(jpath, "capture", "missing (the capture the reconstruction was made from)")
    if not (rec / "points.ply").is_file():
        raise FormatError(rec / "points.ply", None, "no such file (the reconstruction has no fused points)")
    cap = load_capture(resolve_capture(rec, cfg["capture"], capture))
    check_undistorted(cap)
    geometric = (cfg.get("patchmatch") or {}).get("geom_consistency", True)
    maps_dir, kind = (rec / "mvs", "geometric") if geometric else (rec / "mvs" / "photometric", "photometric")
    r = Reconstruction(rec, cap, cfg, maps_dir, kind)
    for v in range(cap.num_views):  # every file there before anything is written
        for sub in ("depth", "normal"):
            p = maps_dir / sub / f"{v:02d}.npy"
            if not p.is_file():
                raise FormatError(p, None, f"no such file (the capture has {cap.num_views} views; is this "
                                           "reconstruction of another capture, or unfinished?)")
    return r


def colour_images(capture: Capture) -> list[np.ndarray]:
    """Per view an 8-bit sRGB ``(H, W, 3)`` photo for people and other tools: the full-on photo, else
    the sum of the six face photos (the same light), else the first photo; exposed so that the
    99.5th percentile over all views is white."""
    if capture.has_set("fullon"):
        imgs = [capture.photos(v, "fullon")[0] for v in range(capture.num_views)]
    elif capture.has_set("faces"):
        imgs = [capture.photos(v, "faces").sum(0) for v in range(capture.num_views)]
    else:
        first = capture.pattern_sets[0].photos[0]
        imgs = [capture.photo(v, first) for v in range(capture.num_views)]
    hi = float(np.percentile(np.concatenate([i.reshape(-1) for i in imgs]), 99.5)) or 1.0
    out = []
    for i in imgs:
        x = np.clip(i / hi, 0, 1)
        x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
        x = np.round(x * 255).astype(np.uint8)
        out.append(np.repeat(x, 3, -1) if x.shape[-1] == 1 else x[..., :3])
    return out
