"""The capture folder: photos of an object under lighting patterns at every turntable view.

Layout (documented in ``docs/formats.md``)::

    CAPTURE/
      capture.json          what was photographed and how to read it (below)
      rig.json              the rig (or capture.json embeds it)
      views/NN/PHOTO.png    one photo per pattern per view (8/16-bit PNG grey or RGB, or float32 .tif)
      views/NN/mask.png     optional object mask (8-bit grey, > 127 = object)
      gt/                   ground truth, simulated captures only

A photo's pixel value ``v`` becomes linear radiance ``decode(v / v_max) * scale`` (``decode`` is
the identity for ``linear`` and the sRGB curve for ``srgb``; ``v_max = 2^bits - 1``, 1 for float
TIFF), ``scale`` being the photo's exposure factor in ``capture.json``; the rig's
``radiometric_scale`` then maps radiance to lumitexel units. A *linear* pattern set rebuilds the
network's measurements as ``radiometric_scale * (scale_pos * B_pos - scale_neg * B_neg)``.

A PNG photo may instead be several exposures (``"exposures": [{"file", "scale"}, ...]``), merged
into one radiance image as it is read (``merge_exposures``: a hat-weighted mean, Debevec & Malik
1997 with a linear camera), so that an 8-bit camera covers a highlight and the dark side at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.files import read_json_document, write_json_atomic
from lumimvs.io.images import read_image
from lumimvs.rig.rig import Rig
from lumimvs.rig.validate import unknown_keys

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


def decode(x: np.ndarray, encoding: str) -> np.ndarray:
    """Encoded values in [0, 1] -> linear: the identity, or the sRGB curve (IEC 61966-2-1)."""
    if encoding == "srgb":
        return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)
    return x


def merge_exposures(values: list[np.ndarray], scales: list[float], encoding: str = "linear") -> np.ndarray:
    """One radiance image from exposures of the same scene: ``values[i]`` in [0, 1] (encoded pixel
    values / their maximum), each meaning ``decode(values[i]) * scales[i]``.

    Each exposure's reading is weighted by the hat ``min(x, 1 - x)`` of its encoded value: zero at
    the clipping level (a saturated reading only bounds the radiance) and at black (no signal), most
    in mid-range, where quantisation and noise matter least relative to the value. A pixel with no
    weight in any exposure takes the largest reading: a pixel saturated in every exposure reads as
    the shortest exposure's clipping level ``max(scales)``, exactly what one saturated photo of that
    exposure reads (so the features' saturation count finds it), and a pixel black in all is 0.
    """
    num = den = fallback = None
    for x, s in zip(values, scales):
        w = np.minimum(x, 1 - x)
        reading = decode(x, encoding) * np.float32(s)
        if num is None:
            num, den, fallback = w * reading, w.copy(), reading
        else:
            num += w * reading
            den += w
            fallback = np.maximum(fallback, reading)
    return np.where(den > 0, num / np.where(den > 0, den, 1), fallback).astype(np.float32)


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


# ------------------------------------------------------------------ loading
def _req(d, key, source, where):
    if not isinstance(d, dict) or key not in d:
        raise FormatError(source, f"{where}.{key}" if where else key, "missing")
    return d[key]


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _finite_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and abs(x) < 1e308 and np.isfinite(x)


def _relative_name(x, jpath, where, what: str) -> str:
    """A file or folder name inside the capture: a non-empty relative path without ``..``."""
    if not isinstance(x, str) or not x or x.startswith(("/", "\\")) or ".." in Path(x).parts or "\0" in x:
        raise FormatError(jpath, where, f"{what} must be a relative path inside the capture, got {x!r}")
    return x


def _scales(s, key, jpath, where, m) -> np.ndarray:
    raw = _req(s, key, jpath, where)
    if not isinstance(raw, list) or not all(_finite_number(v) for v in raw):
        raise FormatError(jpath, f"{where}.{key}", f"must be a list of finite numbers, got {str(raw)[:60]}")
    arr = np.asarray(raw, dtype=np.float64)
    if len(arr) != m:
        raise FormatError(jpath, f"{where}.{key}", f"has {len(arr)} entries for {m} patterns (pattern count mismatch)")
    if np.any(arr < 0):
        raise FormatError(jpath, f"{where}.{key}", f"negative factor {arr.min():g} at pattern {int(np.argmin(arr))} "
                          "(the pos/neg parts are rebuilt with factors >= 0)")
    return arr


def load_capture(root: str | Path) -> Capture:
    """Read and validate ``ROOT/capture.json`` (structure, rig, pattern sets, views).

    Unknown keys are errors (with the closest known key), so that a misspelt field is not
    silently replaced by its default.
    """
    root = Path(root)
    jpath = root / CAPTURE_JSON
    d = read_json_document(jpath, CAPTURE_FORMAT, CAPTURE_VERSION, "not a capture folder?")
    unknown_keys(d, CAPTURE_KEYS, jpath, "", FormatError)
    rig_spec = _req(d, "rig", jpath, "")
    if isinstance(rig_spec, str):
        rig, rig_file = Rig.load(root / _relative_name(rig_spec, jpath, "rig", "the rig file")), rig_spec
    elif isinstance(rig_spec, dict):
        rig, rig_file = Rig.from_dict(rig_spec, source=jpath), None
    else:
        raise FormatError(jpath, "rig", f"must be a file name or the rig document, got {type(rig_spec).__name__}")
    im = _req(d, "image", jpath, "")
    unknown_keys(im, IMAGE_KEYS, jpath, "image", FormatError)
    for k in IMAGE_KEYS:
        _req(im, k, jpath, "image")
    for k in ("width", "height", "channels", "bit_depth"):
        if not _is_int(im[k]):
            raise FormatError(jpath, f"image.{k}", f"must be an integer, got {im[k]!r}")
    if not isinstance(im["file_type"], str) or im["file_type"] not in FILE_TYPES:
        raise FormatError(jpath, "image.file_type", f"must be one of {list(FILE_TYPES)}")
    allowed = (32,) if im["file_type"] == "tiff" else (8, 16)
    if im["bit_depth"] not in allowed:
        raise FormatError(jpath, "image.bit_depth", f"must be one of {allowed} for {im['file_type']}")
    if im["channels"] not in (1, 3):
        raise FormatError(jpath, "image.channels", "must be 1 or 3")
    if not isinstance(im["encoding"], str) or im["encoding"] not in ("linear", "srgb"):
        raise FormatError(jpath, "image.encoding", "must be 'linear' or 'srgb'")
    image = ImageInfo(**{k: im[k] for k in IMAGE_KEYS})
    if (image.width, image.height) != (rig.camera.width, rig.camera.height):
        raise FormatError(jpath, "image", f"photos are {image.width}x{image.height} but the rig's camera is "
                          f"{rig.camera.width}x{rig.camera.height} (rig mismatch)")
    photos = _req(d, "photos", jpath, "")
    if not isinstance(photos, dict) or not photos:
        raise FormatError(jpath, "photos", "must be a non-empty object {NAME: {\"scale\": s}}")
    photo_scale, exposures = {}, {}
    for name, p in photos.items():
        _file_name(name, jpath, f"photos.{name}", "a photo name")
        unknown_keys(p, ("scale", "exposures"), jpath, f"photos.{name}", FormatError)
        if isinstance(p, dict) and "exposures" in p:
            exposures[name] = _exposures(p, image, jpath, f"photos.{name}")
            photo_scale[name] = max(s for _, s in exposures[name])
            continue
        photo_scale[name] = _positive(_req(p, "scale", jpath, f"photos.{name}"), jpath, f"photos.{name}.scale")
    files: dict[str, str] = {}
    for name in photo_scale:  # every photo and exposure is its own file
        for f, _ in exposures.get(name, [(name, None)]):
            if f in files:
                raise FormatError(jpath, f"photos.{name}", f"file {f!r} belongs to photo {files[f]!r} too (one file "
                                  "per photo and exposure)")
            files[f] = name
    sets = []
    raw_sets = _req(d, "pattern_sets", jpath, "")
    if not isinstance(raw_sets, list):
        raise FormatError(jpath, "pattern_sets", "must be a list")
    for i, s in enumerate(raw_sets):
        where = f"pattern_sets[{i}]"
        unknown_keys(s, SET_KEYS["linear"], jpath, where, FormatError)
        kind = _req(s, "kind", jpath, where)
        if not isinstance(kind, str) or kind not in SET_KINDS:
            raise FormatError(jpath, f"{where}.kind", f"must be one of {SET_KINDS}")
        unknown_keys(s, SET_KEYS[kind], jpath, where, FormatError)
        set_name = _req(s, "name", jpath, where)
        if not isinstance(set_name, str) or not set_name:
            raise FormatError(jpath, f"{where}.name", f"must be a non-empty string, got {set_name!r}")
        if any(o.name == set_name for o in sets):
            raise FormatError(jpath, f"{where}.name", f"a second pattern set named {set_name!r}")
        names = _req(s, "photos", jpath, where)
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise FormatError(jpath, f"{where}.photos", "must be a list of photo names")
        for n in names:
            if n not in photo_scale:
                raise FormatError(jpath, f"{where}.photos", f"photo {n!r} is not listed in 'photos'")
        if len(set(names)) != len(names):
            raise FormatError(jpath, f"{where}.photos", "a photo is listed twice")
        meta = s.get("meta", {})
        if not isinstance(meta, dict):
            raise FormatError(jpath, f"{where}.meta", "must be an object")
        ps = PatternSet(set_name, kind, list(names), meta=meta)
        if kind in SET_SIZES and len(names) != SET_SIZES[kind]:
            what = "the full-on photo" if kind == "fullon" else "one per box face"
            raise FormatError(jpath, f"{where}.photos", f"a {kind} set has {SET_SIZES[kind]} photo(s) ({what}), "
                              f"got {len(names)}")
        if kind == "linear":
            ps.pos, ps.neg = _req(s, "pos", jpath, where), _req(s, "neg", jpath, where)
            if not isinstance(ps.pos, list) or not all(isinstance(n, str) for n in ps.pos):
                raise FormatError(jpath, f"{where}.pos", "must be a list of photo names")
            if not isinstance(ps.neg, list) or not all(n is None or isinstance(n, str) for n in ps.neg):
                raise FormatError(jpath, f"{where}.neg", "must be a list of photo names or null")
            m = s.get("n_patterns", len(ps.pos))
            if not _is_int(m) or m < 1:
                raise FormatError(jpath, f"{where}.n_patterns", f"must be a positive integer, got {m!r}")
            for k, arr in (("pos", ps.pos), ("neg", ps.neg)):
                if len(arr) != m:
                    raise FormatError(jpath, f"{where}.{k}", f"has {len(arr)} entries for {m} patterns (pattern count mismatch)")
            ps.scale_pos = _scales(s, "scale_pos", jpath, where, m)
            ps.scale_neg = _scales(s, "scale_neg", jpath, where, m)
            for n in ps.pos + [n for n in ps.neg if n is not None]:
                if n not in names:
                    raise FormatError(jpath, where, f"photo {n!r} of pos/neg is not in the set's photos")
        sets.append(ps)
    views = _req(d, "views", jpath, "")
    if not isinstance(views, list) or not views:
        raise FormatError(jpath, "views", "must be a non-empty list")
    seen_index, seen_dir = {}, {}
    for i, v in enumerate(views):
        unknown_keys(v, VIEW_KEYS, jpath, f"views[{i}]", FormatError)
        for k in ("index", "theta", "dir"):
            _req(v, k, jpath, f"views[{i}]")
        idx = v["index"]
        if not _is_int(idx) or not 0 <= idx < rig.turntable.num_views:
            raise FormatError(jpath, f"views[{i}].index", f"{idx!r} is not a view of the rig's {rig.turntable.num_views}-view turntable")
        if not _finite_number(v["theta"]):
            raise FormatError(jpath, f"views[{i}].theta", f"must be a finite number (radians), got {v['theta']!r}")
        if abs(float(v["theta"]) - rig.turntable.angles[idx]) > 1e-6:
            raise FormatError(jpath, f"views[{i}].theta", f"{v['theta']} differs from the rig's angle "
                              f"{rig.turntable.angles[idx]:.9f} for view {idx} (rig mismatch)")
        vdir = _relative_name(v["dir"], jpath, f"views[{i}].dir", "a view folder")
        key = Path(vdir).as_posix().rstrip("/")
        for seen, value, what in ((seen_index, idx, "index"), (seen_dir, key, "dir")):
            if value in seen:
                raise FormatError(jpath, f"views[{i}].{what}", f"{value!r} is listed twice (views[{seen[value]}] "
                                  "has it too)")
            seen[value] = i
        if v.get("mask") is not None:
            _relative_name(v["mask"], jpath, f"views[{i}].mask", "a mask")
    extra = {k: v for k, v in d.items() if k not in CAPTURE_KEYS[:-1]}
    return Capture(root, rig, image, photo_scale, sets, views, rig_file, extra, exposures)


def _file_name(name, jpath, where, what: str) -> str:
    if not isinstance(name, str) or not name or "/" in name or "\\" in name or name in (".", "..") or "\0" in name:
        raise FormatError(jpath, where, f"{what} is a file name without a folder, got {name!r}")
    return name


def _positive(s, jpath, where) -> float:
    if not _finite_number(s) or s <= 0:
        raise FormatError(jpath, where, f"must be a positive number, got {s!r}")
    return float(s)


def _exposures(p: dict, image: ImageInfo, jpath, where) -> list[tuple[str, float]]:
    """``photos.NAME.exposures``: a non-empty list of ``{"file", "scale"}`` (PNG photos only)."""
    if "scale" in p:
        raise FormatError(jpath, where, "give either 'scale' (one photo) or 'exposures' (several), not both")
    if image.file_type != "png":
        raise FormatError(jpath, f"{where}.exposures", "float TIFF photos are radiance already; exposures merge "
                          "8/16-bit PNG photos")
    raw = p["exposures"]
    if not isinstance(raw, list) or not raw:
        raise FormatError(jpath, f"{where}.exposures", 'must be a non-empty list of {"file": NAME, "scale": s}')
    out = []
    for i, e in enumerate(raw):
        w = f"{where}.exposures[{i}]"
        unknown_keys(e, EXPOSURE_KEYS, jpath, w, FormatError)
        f = _file_name(_req(e, "file", jpath, w), jpath, f"{w}.file", "an exposure's file")
        if f in (x for x, _ in out):
            raise FormatError(jpath, f"{w}.file", f"{f!r} is listed twice")
        out.append((f, _positive(_req(e, "scale", jpath, w), jpath, f"{w}.scale")))
    return out


# ------------------------------------------------------------------ checking
@dataclass
class CheckReport:
    """Result of ``check_capture``: every problem found and per-photo saturation counts."""

    root: Path
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # unusual but possible (the rig's warnings)
    saturated: dict[str, int] = field(default_factory=dict)  # "views/NN/photo" -> saturated pixel count
    photos_checked: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems


def check_capture(root: str | Path) -> CheckReport:
    """Read every file of a capture; collect all problems (names each file) instead of stopping at one."""
    import warnings

    root = Path(root)
    with warnings.catch_warnings():  # the rig's warnings go into the report instead
        warnings.simplefilter("ignore")
        cap = load_capture(root)  # structural errors are fatal and raised
    rep = CheckReport(root)
    rep.warnings = cap.rig.check(root / cap.rig_file if cap.rig_file else root / CAPTURE_JSON)
    names = list(cap.photo_scale)
    listed = {cap.view_dir(v).resolve() for v in range(cap.num_views)}
    for parent in sorted({d.parent for d in listed}):
        for d in sorted(parent.iterdir()) if parent.is_dir() and parent != root.resolve() else ():
            if d.is_dir() and not d.name.startswith(".") and d.resolve() not in listed:
                rep.warnings.append(f"{d}: a view folder that capture.json does not list (left by an earlier capture?); "
                                    "it is not read")
    for v in range(cap.num_views):
        vdir = cap.view_dir(v)
        if not vdir.is_dir():
            rep.problems.append(f"{vdir}: missing view folder")
            continue
        expected = {p.name for n in names for p in cap.photo_files(v, n)}
        mpath = cap.mask_path(v)
        if mpath is not None:
            expected.add(mpath.name)
        for f in sorted(p.name for p in vdir.iterdir() if p.is_file() and not p.name.startswith(".")):
            if f not in expected:
                rep.problems.append(f"{vdir / f}: extra file not listed in capture.json")
        for n in names:
            _check_photo(cap, v, n, root, rep)
        if mpath is not None:
            try:
                m = cap.mask(v)
                if not m.any():
                    rep.problems.append(f"{mpath}: empty mask (no object pixel)")
            except FormatError as e:
                rep.problems.append(str(e))
    return rep


def _check_photo(cap: Capture, v: int, name: str, root: Path, rep: CheckReport) -> None:
    """One photo's files into ``rep``: problems, and its saturated pixels (for exposures: the pixels
    saturated in every exposure, the only ones the merge cannot read, under the shortest exposure's file)."""
    clipped, paths, complete = None, cap.photo_files(v, name), True
    for path in paths:
        if not path.is_file():
            rep.problems.append(f"{path}: missing photo")
            complete = False
            continue
        try:
            raw = read_image(path, (cap.image.width, cap.image.height))
            check_photo_array(raw, cap.image, path)
        except FormatError as e:
            rep.problems.append(str(e))
            complete = False
            continue
        rep.photos_checked += 1
        if raw.dtype == np.float32:
            if not np.all(np.isfinite(raw)):
                rep.problems.append(f"{path}: {int(np.sum(~np.isfinite(raw)))} NaN/inf values")
            if np.any(raw < 0):
                rep.problems.append(f"{path}: {int(np.sum(raw < 0))} negative values")
            continue
        at_max = (raw if raw.ndim == 3 else raw[..., None]) == cap.image.max_value
        clipped = at_max if clipped is None else clipped & at_max
    if clipped is not None and complete:
        sat = int(np.sum(np.any(clipped, axis=-1)))
        if sat:
            key = paths[int(np.argmax([s for _, s in cap.exposures[name]]))] if name in cap.exposures else paths[0]
            rep.saturated[str(key.relative_to(root))] = sat
