"""``load_capture``: ``capture.json`` read and validated into a ``Capture`` (structure, rig,
pattern sets, views); every error a ``FormatError`` naming the file and the key.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lumimvs.capture.folder import (
    CAPTURE_FORMAT,
    CAPTURE_JSON,
    CAPTURE_KEYS,
    CAPTURE_VERSION,
    EXPOSURE_KEYS,
    FILE_TYPES,
    IMAGE_KEYS,
    SET_KEYS,
    SET_KINDS,
    SET_SIZES,
    VIEW_KEYS,
    Capture,
    ImageInfo,
    PatternSet,
)
from lumimvs.errors import FormatError
from lumimvs.io.files import read_json_document
from lumimvs.rig.rig import Rig
from lumimvs.rig.validate import unknown_keys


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
