"""``Rig`` = LEDs + camera + turntable, its ``rig.json`` format and the built-in presets."""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lumimvs.errors import RigError
from lumimvs.io.files import write_json_atomic
from lumimvs.rig.camera import Camera
from lumimvs.rig.layout import BoxLayout
from lumimvs.rig.leds import AngularProfile, LedArray, validate_led_arrays
from lumimvs.rig.turntable import MAX_VIEWS, Turntable
from lumimvs.rig.validate import RigWarning, matrix, number, positive_int, require, unknown_keys

RIG_FORMAT = "lumimvs.rig"
RIG_VERSION = 1
RIG_KEYS = ("format", "version", "units", "name", "leds", "camera", "turntable", "working_volume", "radiometric_scale")
LED_KEYS = ("profile", "box", "positions", "normals", "file", "intensity", "intensities")
BOX_KEYS = ("leds_per_side", "pitch", "half_extent")
MAX_LEDS_PER_SIDE = 1024
"""Box faces of at most 1024 x 1024 LEDs (6.3 M LEDs; the paper's rig has 64 x 64)."""
MAX_INTENSITY = 1e30
"""LED intensities above this overflow the float32 renderer once divided by r^2 and summed."""
MAX_COORDINATE = 1e7
"""LED positions and the camera centre within 10 km of the origin (mm); beyond, a unit mistake."""


@dataclass
class Rig:
    """A calibrated lightstage.

    Attributes:
        leds: the LEDs (world frame, mm).
        camera: the (single, fixed) camera.
        turntable: the turntable angles of the views.
        working_volume: ``(2, 3)`` min and max corner (mm, object frame) where objects and
            training samples live.
        radiometric_scale: factor from camera values to lumitexel units (``B = scale * pixel``).
        name: preset name or a free label.
    """

    leds: LedArray
    camera: Camera
    turntable: Turntable
    working_volume: np.ndarray = field(default_factory=lambda: np.array([[-75.0, -75, -30], [75, 75, 120]]))
    radiometric_scale: float = 1.0
    name: str = "custom"

    @property
    def n_leds(self) -> int:
        return len(self.leds)

    # ---------------------------------------------------------------- JSON
    def to_dict(self) -> dict:
        leds: dict = {"profile": self.leds.profile.to_dict()}
        intens = self.leds.intensities
        uniform = bool(np.all(intens == intens[0]))
        if isinstance(self.leds.layout, BoxLayout):
            pos, nor = self.leds.layout.geometry()
            if np.array_equal(pos, self.leds.positions) and np.array_equal(nor, self.leds.normals):
                leds["box"] = self.leds.layout.to_dict()
        if "box" not in leds:
            leds["positions"] = self.leds.positions.tolist()
            leds["normals"] = self.leds.normals.tolist()
        if uniform:
            leds["intensity"] = float(intens[0])
        else:
            leds["intensities"] = intens.tolist()
        return {
            "format": RIG_FORMAT,
            "version": RIG_VERSION,
            "units": "mm",
            "name": self.name,
            "leds": leds,
            "camera": self.camera.to_dict(),
            "turntable": self.turntable.to_dict(),
            "working_volume": {"min": self.working_volume[0].tolist(), "max": self.working_volume[1].tolist()},
            "radiometric_scale": float(self.radiometric_scale),
        }

    @classmethod
    def from_dict(cls, d, source=None, base_dir: Path | None = None) -> Rig:
        """Build a rig from its JSON document; every problem raises ``RigError`` naming the field."""
        require(d, (), source, "")
        unknown_keys(d, RIG_KEYS, source, "")
        require(d, ("format", "leds", "camera", "turntable"), source, "")
        if d["format"] != RIG_FORMAT:
            raise RigError(source, "format", f"expected {RIG_FORMAT!r}, got {d['format']!r}")
        version = d.get("version", RIG_VERSION)
        if version != RIG_VERSION:
            raise RigError(source, "version", f"unsupported version {version!r} (this lumimvs reads {RIG_VERSION})")
        if d.get("units", "mm") != "mm":
            raise RigError(source, "units", f"only 'mm' is supported, got {d['units']!r}")
        leds = _leds_from_dict(d["leds"], source, base_dir)
        camera = Camera.from_dict(d["camera"], source)
        turntable = _turntable_from_dict(d["turntable"], source)
        wv = d.get("working_volume", {"min": [-75, -75, -30], "max": [75, 75, 120]})
        unknown_keys(wv, ("min", "max"), source, "working_volume")
        require(wv, ("min", "max"), source, "working_volume")
        lo = matrix(wv["min"], (3,), source, "working_volume.min")
        hi = matrix(wv["max"], (3,), source, "working_volume.max")
        if np.any(hi <= lo):
            raise RigError(source, "working_volume", "max must exceed min on every axis")
        scale = number(d.get("radiometric_scale", 1.0), source, "radiometric_scale", positive=True)
        name = d.get("name", "custom")
        if not isinstance(name, str):
            raise RigError(source, "name", "must be a string")
        rig = cls(leds, camera, turntable, np.stack([lo, hi]), scale, name)
        for w in rig.check(source):
            warnings.warn(w, RigWarning, stacklevel=2)
        return rig

    def check(self, source=None) -> list[str]:
        """Physical sanity of the rig: raises ``RigError`` for what cannot be a working lightstage
        (LEDs emitting away from the working volume, no light at all, absurd sizes, a camera that
        does not see the working volume, two views at one angle) and returns warnings for what a
        real rig may have (dead LEDs, part of the working volume outside the image)."""
        warn = []
        leds, cam = self.leds, self.camera
        lo, hi = self.working_volume
        far = np.abs(leds.positions).max(axis=1) > MAX_COORDINATE
        if far.any():
            raise RigError(source, "leds.positions", f"LED {int(np.argmax(far))} is more than {MAX_COORDINATE:g} mm "
                           "from the origin (units are mm)")
        # an LED lights the working volume if some point of it (on the turntable: the box around the
        # swept cylinder) lies in front of the LED's emission plane; the maximum is at a corner
        r = float(np.max(np.abs(np.stack([lo[:2], hi[:2]]))))
        corners = np.array([[x, y, z] for x in (-r, r) for y in (-r, r) for z in (lo[2], hi[2])])
        facing = np.einsum("lj,lcj->lc", leds.normals, corners[None] - leds.positions[:, None]).max(axis=1)
        away = facing <= 0
        if away.any():
            raise RigError(source, "leds.normals", f"{int(away.sum())} LED(s) emit away from the working volume "
                           f"(first: LED {int(np.argmax(away))}); emission normals point into the box")
        e = leds.intensities
        if not np.any(e > 0):
            raise RigError(source, "leds.intensity", "every LED has intensity 0: nothing lights the object")
        if e.max() > MAX_INTENSITY:
            raise RigError(source, "leds.intensities", f"absurd intensity {e.max():g} (at most {MAX_INTENSITY:g}; "
                           "the float32 renderer overflows)")
        if np.any(e == 0):
            warn.append(f"{source or '<rig>'}: field 'leds.intensities': {int(np.sum(e == 0))} LED(s) have intensity 0 "
                        "(dead LEDs?)")
        if np.abs(cam.center).max() > MAX_COORDINATE:
            raise RigError(source, "camera.cam_from_world.t", f"the camera centre {cam.center.tolist()} is more than "
                           f"{MAX_COORDINATE:g} mm from the origin (units are mm)")
        # the cylinder the working volume sweeps on the turntable (as the presets frame it): rims and axis
        radius = float(np.max(np.abs(np.stack([lo[:2], hi[:2]]))))
        phi = np.linspace(0, 2 * np.pi, 72, endpoint=False)
        rim = np.concatenate([np.stack([radius * np.cos(phi), radius * np.sin(phi), np.full_like(phi, z)], -1)
                              for z in (lo[2], hi[2])])
        axis_pts = np.array([[0.0, 0.0, lo[2]], [0.0, 0.0, (lo[2] + hi[2]) / 2], [0.0, 0.0, hi[2]]])
        pts = np.concatenate([axis_pts, rim])
        pc = pts @ cam.cam_from_world[:3, :3].T + cam.cam_from_world[:3, 3]
        uv, z = cam.project(pts)
        with np.errstate(invalid="ignore"):
            inside = (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= cam.width - 0.5) & (uv[:, 1] >= -0.5) \
                & (uv[:, 1] <= cam.height - 0.5)
        if pc[1, 2] <= 0 or not inside[:3].any():
            raise RigError(source, "camera", "the camera does not see the working volume (its centre on the turntable "
                           f"axis, {axis_pts[1].tolist()} mm, is {'behind the camera' if pc[1, 2] <= 0 else 'outside the image'})")
        if not inside.all():
            warn.append(f"{source or '<rig>'}: field 'camera': {int((~inside).sum())} of {len(pts)} points of the volume "
                        "swept by the working volume lie outside the image (objects there are cut off)")
        ang = np.mod(self.turntable.angles, 2 * np.pi)
        order = np.argsort(ang)
        gaps = np.diff(np.concatenate([ang[order], ang[order[:1]] + 2 * np.pi]))
        if len(ang) > 1 and gaps.min() < 1e-9:
            k = int(np.argmin(gaps))
            i, j = sorted((int(order[k]), int(order[(k + 1) % len(ang)])))
            raise RigError(source, "turntable.angles", f"views {i} and {j} have the same angle "
                           f"({ang[i]:.9f} rad): two photos of one pose give the stereo nothing")
        return warn

    def save(self, path: str | Path) -> Path:
        """Write ``rig.json`` atomically."""
        return write_json_atomic(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> Rig:
        path = Path(path)
        if not path.is_file():
            raise RigError(path, None, "no such file")
        try:
            text = path.read_bytes().decode("utf-8")
        except UnicodeDecodeError as e:
            raise RigError(path, None, f"not UTF-8 text (byte {e.start}: {e.reason}); rig.json is JSON in UTF-8") from None
        except OSError as e:
            raise RigError(path, None, f"not readable ({e.strerror})") from None
        try:
            d = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as e:
            raise RigError(path, None, f"not valid JSON ({e})") from None
        return cls.from_dict(d, source=path, base_dir=path.parent)

    def fingerprint(self) -> str:
        """Short hash of what a trained model depends on: the LEDs, the camera centre (the view
        direction of every surface point), the working volume and the radiometric scale.

        Not the image resolution, intrinsics or turntable angles: a model trained on the preset
        works at any ``--scale`` and view count; models record this and refuse other rigs.
        """
        d = self.to_dict()
        physics = {"leds": d["leds"], "camera_center": np.round(self.camera.center, 6).tolist(),
                   "working_volume": d["working_volume"], "radiometric_scale": d["radiometric_scale"]}
        blob = json.dumps(physics, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def scaled(self, scale: float) -> Rig:
        """The same rig with the camera image resampled by ``scale``."""
        return Rig(self.leds, self.camera.scaled(scale), self.turntable, self.working_volume.copy(),
                   self.radiometric_scale, self.name)


def _leds_from_dict(d, source, base_dir) -> LedArray:
    if not isinstance(d, dict):
        raise RigError(source, "leds", "expected an object")
    unknown_keys(d, LED_KEYS, source, "leds")
    profile = AngularProfile.from_dict(d.get("profile", {"type": "cosine"}), source)
    forms = [k for k in ("box", "positions", "file") if k in d]
    if len(forms) != 1:
        raise RigError(source, "leds", "give exactly one of 'box', 'positions' (+ 'normals') or 'file' (an .npz)")
    layout = None
    intens = None
    if "box" in d:
        b = d["box"]
        unknown_keys(b, BOX_KEYS, source, "leds.box")
        require(b, BOX_KEYS, source, "leds.box")
        n = positive_int(b["leds_per_side"], source, "leds.box.leds_per_side", MAX_LEDS_PER_SIDE)
        pitch = number(b["pitch"], source, "leds.box.pitch", positive=True)
        half = matrix(b["half_extent"], (3,), source, "leds.box.half_extent")
        try:
            layout = BoxLayout(n, pitch, tuple(float(v) for v in half))
        except RigError as e:
            raise RigError(source, e.field, e.problem) from None
        pos, nor = layout.geometry()
    elif "positions" in d:
        require(d, ("normals",), source, "leds")
        pos = matrix(d["positions"], (-1, 3), source, "leds.positions")
        nor = matrix(d["normals"], (-1, 3), source, "leds.normals")
    else:
        if not isinstance(d["file"], str):
            raise RigError(source, "leds.file", f"expected a file name, got {d['file']!r}")
        path = Path(d["file"]) if base_dir is None else base_dir / d["file"]
        if not path.is_file():
            raise RigError(source, "leds.file", f"{path}: no such file")
        try:
            with np.load(path) as z:
                arrays = {k: z[k] for k in z.files}
        except Exception as e:  # numpy raises several types for a bad archive
            raise RigError(path, None, f"not a readable .npz ({e})") from None
        for k in ("positions", "normals"):
            if k not in arrays:
                raise RigError(path, k, "missing array")
        pos = matrix(arrays["positions"], (-1, 3), path, "positions")
        nor = matrix(arrays["normals"], (-1, 3), path, "normals")
        if "intensities" in arrays:
            intens = matrix(arrays["intensities"], (len(pos),), path, "intensities")
    if "intensities" in d:
        intens = matrix(d["intensities"], (len(pos),), source, "leds.intensities")
    elif "intensity" in d:
        intens = np.full(len(pos), number(d["intensity"], source, "leds.intensity", nonnegative=True))
    if intens is None:
        raise RigError(source, "leds.intensity", "missing (give 'intensity' or 'intensities')")
    validate_led_arrays(pos, nor, intens, source)
    return LedArray(pos, nor, intens, profile, layout)


def _turntable_from_dict(d, source) -> Turntable:
    unknown_keys(d, ("num_views", "angles"), source, "turntable")
    if not isinstance(d, dict) or ("num_views" in d) == ("angles" in d):
        raise RigError(source, "turntable", "give exactly one of 'num_views' or 'angles' (radians)")
    if "num_views" in d:
        return Turntable.uniform(positive_int(d["num_views"], source, "turntable.num_views", MAX_VIEWS))
    angles = matrix(d["angles"], (-1,), source, "turntable.angles")
    if len(angles) == 0:
        raise RigError(source, "turntable.angles", "empty")
    if len(angles) > MAX_VIEWS:
        raise RigError(source, "turntable.angles", f"{len(angles)} views is absurd (at most {MAX_VIEWS})")
    return Turntable(angles)


# ------------------------------------------------------------------- presets
PAPER_BOX_HALF_EXTENT = (368.0, 368.0, 357.0)
PAPER_CAMERA_EYE = (-395.0, 14.0, 325.0)
PAPER_SENSOR = (4096, 3000)
DEFAULT_WORKING_VOLUME = np.array([[-75.0, -75.0, -30.0], [75.0, 75.0, 120.0]])


def unit_fullon_intensity(positions, normals, profile: AngularProfile, point=(0, 0, 0), normal=(0, 0, 1)) -> float:
    """LED intensity at which a white Lambertian point (rho_d = 1) at ``point`` with ``normal``
    measures 1 under the full-on pattern (the default radiometric normalisation of DESIGN.md)."""
    d = positions - np.asarray(point, dtype=np.float64)
    r2 = np.sum(d * d, axis=1)
    wi = d / np.sqrt(r2)[:, None]
    cos_p = np.clip(wi @ np.asarray(normal, dtype=np.float64), 0, None)
    psi = profile(np.clip(-np.sum(wi * normals, axis=1), 0, None))
    return float(1.0 / np.sum(psi * cos_p / (np.pi * r2)))


def _framing_camera(eye, working_volume, sensor, margin: float = 0.04) -> Camera:
    """Camera at ``eye`` looking at the working volume's centre, focal length chosen so the
    cylinder swept by the working volume on the turntable just fits the sensor."""
    lo, hi = working_volume
    target = (lo + hi) / 2
    target[:2] = 0.0  # the turntable axis
    cfw = Camera.look_at(eye, target)
    radius = float(np.max(np.abs(np.stack([lo[:2], hi[:2]]))))
    phi = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    rim = np.concatenate([np.stack([radius * np.cos(phi), radius * np.sin(phi), np.full_like(phi, z)], -1)
                          for z in (lo[2], hi[2])])
    pc = rim @ cfw[:3, :3].T + cfw[:3, 3]
    xn, yn = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
    w, h = sensor
    f = (1 - margin) * min((w / 2) / np.abs(xn).max(), (h / 2) / np.abs(yn).max())
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    return Camera(w, h, K, cfw)


def make_box_rig(name: str, leds_per_side: int, pitch: float, num_views: int = 24, scale: float = 1.0) -> Rig:
    if num_views is None or isinstance(num_views, bool) or not isinstance(num_views, (int, np.integer)) \
            or not 1 <= num_views <= MAX_VIEWS:
        raise RigError(None, "--views", f"must be an integer from 1 to {MAX_VIEWS}, got {num_views!r}")
    layout = BoxLayout(leds_per_side, pitch, PAPER_BOX_HALF_EXTENT)
    pos, nor = layout.geometry()
    profile = AngularProfile("cosine")
    intensity = unit_fullon_intensity(pos, nor, profile)
    leds = LedArray(pos, nor, np.full(len(pos), intensity), profile, layout)
    camera = _framing_camera(np.array(PAPER_CAMERA_EYE), DEFAULT_WORKING_VOLUME, PAPER_SENSOR)
    if scale != 1.0 or not np.isfinite(scale):
        camera = camera.scaled(scale)
    return Rig(leds, camera, Turntable.uniform(num_views), DEFAULT_WORKING_VOLUME.copy(), 1.0, name)


PRESETS = {
    "lightstage-paper": dict(leds_per_side=64, pitch=10.0),  # the paper's 24,576 LEDs
    "lightstage-lite": dict(leds_per_side=16, pitch=40.0),   # the same box, 1,536 LEDs, for tests
}


def get_preset(name: str, scale: float = 1.0, num_views: int = 24) -> Rig:
    """A built-in rig: ``lightstage-paper`` or ``lightstage-lite``; ``scale`` resamples the camera
    (``scale = 0.125`` gives the 512 x 375 version of the 4096 x 3000 sensor)."""
    if name not in PRESETS:
        raise RigError(None, None, f"unknown rig preset {name!r}; presets: {', '.join(PRESETS)}")
    return make_box_rig(name, num_views=num_views, scale=scale, **PRESETS[name])


def load_rig(spec: str | Path, scale: float | None = None) -> Rig:
    """A preset name or a path to ``rig.json``; ``scale`` (if given) resamples the camera."""
    if str(spec) in PRESETS:
        return get_preset(str(spec), scale=1.0 if scale is None else scale)
    path = Path(spec)
    if not path.exists():
        raise RigError(path, None, f"no such file, and not a preset ({', '.join(PRESETS)})")
    if path.is_dir():
        raise RigError(path, None, "is a folder; give a rig.json file or a preset name")
    rig = Rig.load(path)
    return rig.scaled(scale) if scale is not None else rig
