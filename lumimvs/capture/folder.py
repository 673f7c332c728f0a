"""A capture folder in memory: ``Capture`` (photos, masks and measurements read on demand), its
``PatternSet`` and ``ImageInfo``, and the format's names and keys.

The format is described in ``lumimvs.capture.format`` and ``docs/formats.md``; ``load_capture``
(``lumimvs.capture.loader``) builds a ``Capture`` from ``capture.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lumimvs.capture.exposures import decode, merge_exposures
from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.files import write_json_atomic
from lumimvs.io.images import read_image
from lumimvs.rig.rig import Rig

CAPTURE_FORMAT = "lumimvs.capture"
CAPTURE_VERSION = 1
CAPTURE_JSON = "capture.json"
MASK_NAME = "mask"
SET_KINDS = ("linear", "fullon", "faces")
FILE_TYPES = {"png": ".png", "tiff": ".tif"}
CAPTURE_KEYS = ("format", "version", "rig", "image", "photos", "pattern_sets", "views", "simulation")
IMAGE_KEYS = ("width", "height", "channels", "bit_depth", "encoding", "file_type")
SET_KEYS = {"linear": ("name", "kind", "photos", "n_patterns", "pos", "neg", "scale_pos", "scale_neg", "meta"),
            "fullon": ("name", "kind", "photos", "meta"), "faces": ("name", "kind", "photos", "meta")}
VIEW_KEYS = ("index", "theta", "dir", "mask")
EXPOSURE_KEYS = ("file", "scale")
SET_SIZES = {"fullon": 1, "faces": 6}
"""Photos of a fixed-size set: the full-on photo, and one photo per box face (``FACES`` order)."""


@dataclass
class PatternSet:
    """Photos that belong together.

    Attributes:
        name: e.g. ``"model"``, ``"fullon"``, ``"faces"``.
        kind: ``"linear"`` (pos/neg photos that rebuild measurements), ``"fullon"`` (all LEDs on),
            or ``"faces"`` (each box face lit alone, in ``FACES`` order).
        photos: photo names of the set, in order.
        pos, neg: ``linear`` only: per pattern the positive / negative photo (``None`` for an
            empty negative part).
        scale_pos, scale_neg: ``linear`` only: ``(m,)`` factors of the rebuild.
        meta: free information (the model fingerprint, the pattern file).
    """

    name: str
    kind: str
    photos: list[str]
    pos: list[str] | None = None
    neg: list[str | None] | None = None
    scale_pos: np.ndarray | None = None
    scale_neg: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    @property
    def n_patterns(self) -> int:
        return len(self.pos) if self.kind == "linear" else len(self.photos)

    def to_dict(self) -> dict:
        d: dict[str, Any] = {"name": self.name, "kind": self.kind, "photos": list(self.photos)}
        if self.kind == "linear":
            d.update(n_patterns=self.n_patterns, pos=list(self.pos), neg=list(self.neg),
                     scale_pos=[float(v) for v in self.scale_pos], scale_neg=[float(v) for v in self.scale_neg])
        if self.meta:
            d["meta"] = self.meta
        return d


@dataclass
class ImageInfo:
    width: int
    height: int
    channels: int      # 1 (grey) or 3 (RGB)
    bit_depth: int     # 8 or 16 (PNG) or 32 (float TIFF)
    encoding: str      # "linear" or "srgb"
    file_type: str     # "png" or "tiff"

    @property
    def suffix(self) -> str:
        return FILE_TYPES[self.file_type]

    @property
    def max_value(self) -> float:
        return 1.0 if self.file_type == "tiff" else float(2**self.bit_depth - 1)


@dataclass
class Capture:
    """A loaded, validated ``capture.json`` (photos are read on demand)."""

    root: Path
    rig: Rig
    image: ImageInfo
    photo_scale: dict[str, float]
    pattern_sets: list[PatternSet]
    views: list[dict]
    rig_file: str | None = "rig.json"
    extra: dict = field(default_factory=dict)
    exposures: dict[str, list[tuple[str, float]]] = field(default_factory=dict)
    """Photos taken as several exposures: name -> ``[(file name, exposure factor), ...]``; their
    ``photo_scale`` is the largest factor (the shortest exposure's clipping level: a pixel saturated
    in every exposure reads as it, and is counted as saturated as a single photo's would be)."""

    # ----------------------------------------------------------- accessors
    @property
    def num_views(self) -> int:
        return len(self.views)

    def view_dir(self, v: int) -> Path:
        return self.root / self.views[v]["dir"]

    def photo_path(self, v: int, name: str) -> Path:
        return self.view_dir(v) / f"{name}{self.image.suffix}"

    def photo_files(self, v: int, name: str) -> list[Path]:
        """The files photo ``name`` is read from at view ``v``: itself, or each of its exposures."""
        if name in self.exposures:
            return [self.view_dir(v) / f"{f}{self.image.suffix}" for f, _ in self.exposures[name]]
        return [self.photo_path(v, name)]

    def mask_path(self, v: int) -> Path | None:
        m = self.views[v].get("mask")
        return None if m is None else self.root / m

    def theta(self, v: int) -> float:
        return float(self.views[v]["theta"])

    def pattern_set(self, name: str) -> PatternSet:
        for s in self.pattern_sets:
            if s.name == name:
                return s
        raise LumimvsError(f"{self.root / CAPTURE_JSON}: no pattern set {name!r} (have {[s.name for s in self.pattern_sets]})")

    def has_set(self, name: str) -> bool:
        return any(s.name == name for s in self.pattern_sets)

    def photo(self, v: int, name: str) -> np.ndarray:
        """Linear radiance ``(H, W, C)`` float32 of photo ``name`` at view index ``v`` (its exposures merged)."""
        values = [self._values(p) for p in self.photo_files(v, name)]
        if name in self.exposures:
            return merge_exposures(values, [s for _, s in self.exposures[name]], self.image.encoding)
        return decode(values[0], self.image.encoding) * np.float32(self.photo_scale[name])

    def _values(self, path: Path) -> np.ndarray:
        """Pixel values of one file scaled to [0, 1] (still encoded), ``(H, W, C)`` float32."""
        raw = read_image(path, (self.image.width, self.image.height))
        check_photo_array(raw, self.image, path)
        x = raw.astype(np.float32) / np.float32(self.image.max_value)
        return x[..., None] if x.ndim == 2 else x

    def photos(self, v: int, set_name: str) -> np.ndarray:
        """All photos of a set at view ``v``: ``(n, H, W, C)`` radiance."""
        return np.stack([self.photo(v, n) for n in self.pattern_set(set_name).photos])

    def measurements(self, v: int, set_name: str = "model") -> np.ndarray:
        """Rebuilt measurements ``(H, W, C, m)`` of a linear set, in lumitexel units."""
        s = self.pattern_set(set_name)
        if s.kind != "linear":
            raise LumimvsError(f"pattern set {set_name!r} is {s.kind}, not linear: no measurements to rebuild")
        pos = np.stack([self.photo(v, n) for n in s.pos], axis=-1)
        neg = np.stack([self.photo(v, n) if n is not None else np.zeros_like(pos[..., 0]) for n in s.neg], axis=-1)
        out = s.scale_pos.astype(np.float32) * pos - s.scale_neg.astype(np.float32) * neg
        return out * np.float32(self.rig.radiometric_scale)

    def mask(self, v: int) -> np.ndarray | None:
        """Object mask ``(H, W)`` bool at view ``v``, or ``None`` if the capture has none."""
        p = self.mask_path(v)
        if p is None:
            return None
        m = read_image(p, (self.image.width, self.image.height))
        if m.shape != (self.image.height, self.image.width) or m.dtype != np.uint8:
            raise FormatError(p, None, f"mask must be 8-bit grey {self.image.width}x{self.image.height}, got {m.shape} {m.dtype}")
        return m > 127

    # ---------------------------------------------------------------- JSON
    def to_dict(self) -> dict:
        d = {
            "format": CAPTURE_FORMAT, "version": CAPTURE_VERSION,
            "rig": self.rig_file if self.rig_file else self.rig.to_dict(),
            "image": vars(self.image).copy(),
            "photos": {k: {"exposures": [{"file": f, "scale": float(s)} for f, s in self.exposures[k]]}
                       if k in self.exposures else {"scale": float(v)} for k, v in self.photo_scale.items()},
            "pattern_sets": [s.to_dict() for s in self.pattern_sets],
            "views": self.views,
        }
        d.update(self.extra)
        return d

    def save(self) -> Path:
        """Write ``capture.json`` (and ``rig.json`` if referenced) atomically."""
        if self.rig_file:
            self.rig.save(self.root / self.rig_file)
        return write_json_atomic(self.root / CAPTURE_JSON, self.to_dict())


def check_photo_array(raw: np.ndarray, info: ImageInfo, path: Path) -> None:
    """Raise ``FormatError`` if a photo's size, channels or bit depth disagree with ``capture.json``."""
    h, w = raw.shape[:2]
    c = 1 if raw.ndim == 2 else raw.shape[2]
    if (w, h) != (info.width, info.height):
        raise FormatError(path, None, f"size {w}x{h}, capture.json says {info.width}x{info.height}")
    if c != info.channels:
        raise FormatError(path, None, f"{c} channel(s), capture.json says {info.channels}")
    want = {8: np.uint8, 16: np.uint16, 32: np.float32}[info.bit_depth]
    if raw.dtype != want:
        raise FormatError(path, None, f"pixel type {raw.dtype}, capture.json says {info.bit_depth}-bit")
