"""LED arrays: positions, emission normals, intensities and the angular emission profile Psi.

An LED ``l`` at ``x_l`` with emission normal ``n_l`` (unit, pointing into the box) lights a surface
point ``p`` from the unit direction ``w_i = (x_l - x_p) / |x_l - x_p|``; its emission factor is
``Psi(max(0, -w_i . n_l))``. Positions are in millimetres, in the world (rig) frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lumimvs.errors import RigError

PROFILE_KINDS = ("cosine", "cosine_power", "table")


@dataclass(frozen=True)
class AngularProfile:
    """Angular distribution Psi of an LED's emission, a function of ``cos`` of the emission angle.

    Attributes:
        kind: ``"cosine"`` (Psi = cos, a Lambertian emitter), ``"cosine_power"`` (Psi = cos**exponent)
            or ``"table"`` (Psi tabulated against the angle from the emission normal).
        exponent: exponent of ``"cosine_power"``.
        angles_deg: ``"table"`` only: increasing angles in degrees, starting at 0, at most 90.
        values: ``"table"`` only: Psi at those angles (>= 0); linear in angle between entries,
            zero beyond the last angle.
    """

    kind: str = "cosine"
    exponent: float = 1.0
    angles_deg: tuple[float, ...] | None = None
    values: tuple[float, ...] | None = None

    def __post_init__(self):
        # canonical floats, so that equal profiles serialise (and fingerprint) identically
        object.__setattr__(self, "exponent", float(self.exponent))
        for name in ("angles_deg", "values"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, tuple(float(x) for x in v))
        _validate_profile(self, "leds.profile", None)

    def __call__(self, cos: np.ndarray) -> np.ndarray:
        """Psi at ``cos`` of the emission angle (numpy, any shape; negative cos gives 0)."""
        c = np.clip(np.asarray(cos, dtype=np.float64), 0.0, 1.0)
        if self.kind == "cosine":
            return c
        if self.kind == "cosine_power":
            return c**self.exponent
        angle = np.degrees(np.arccos(c))
        a = np.asarray(self.angles_deg, dtype=np.float64)
        v = np.asarray(self.values, dtype=np.float64)
        out = np.interp(angle, a, v)
        out = np.where(angle > a[-1], 0.0, out)
        return np.where(np.asarray(cos) > 0, out, 0.0)

    def to_dict(self) -> dict[str, Any]:
        if self.kind == "cosine":
            return {"type": "cosine"}
        if self.kind == "cosine_power":
            return {"type": "cosine_power", "exponent": float(self.exponent)}
        return {"type": "table", "angles_deg": list(self.angles_deg), "values": list(self.values)}

    @classmethod
    def from_dict(cls, d: Any, source=None, where: str = "leds.profile") -> AngularProfile:
        if not isinstance(d, dict):
            raise RigError(source, where, f"expected an object, got {type(d).__name__}")
        from lumimvs.rig.validate import unknown_keys

        kind = d.get("type")
        if not isinstance(kind, str) or kind not in PROFILE_KINDS:
            raise RigError(source, f"{where}.type", f"must be one of {PROFILE_KINDS}, got {kind!r}")
        unknown_keys(d, {"cosine": ("type",), "cosine_power": ("type", "exponent"),
                         "table": ("type", "angles_deg", "values")}[kind], source, where)
        if kind == "cosine":
            return cls("cosine")
        if kind == "cosine_power":
            if "exponent" not in d:
                raise RigError(source, f"{where}.exponent", "missing")
            e = d["exponent"]
            if isinstance(e, bool) or not isinstance(e, (int, float)) or not np.isfinite(float(e) if abs(e) < 1e308 else np.inf) \
                    or e <= 0:
                raise RigError(source, f"{where}.exponent", f"must be a positive number, got {e!r}")
            return cls("cosine_power", exponent=float(e))
        for key in ("angles_deg", "values"):
            if key not in d:
                raise RigError(source, f"{where}.{key}", "missing")
        angles = _float_tuple(d["angles_deg"], source, f"{where}.angles_deg")
        values = _float_tuple(d["values"], source, f"{where}.values")
        try:
            return cls("table", angles_deg=angles, values=values)
        except RigError as e:  # re-raise with the file name
            raise RigError(source, e.field, e.problem) from None

    def resampled_on_cos(self, n: int = 4097) -> np.ndarray:
        """Psi sampled at ``cos = linspace(0, 1, n)``, the lookup table of the fast kernel."""
        return self(np.linspace(0.0, 1.0, n)).astype(np.float32)


def _float_tuple(x, source, where) -> tuple[float, ...]:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise RigError(source, where, "must be a list of numbers") from None
    if arr.ndim != 1:
        raise RigError(source, where, f"must be a flat list of numbers, got shape {arr.shape}")
    return tuple(float(v) for v in arr)


def _validate_profile(p: AngularProfile, where: str, source) -> None:
    if p.kind not in PROFILE_KINDS:
        raise RigError(source, f"{where}.type", f"must be one of {PROFILE_KINDS}, got {p.kind!r}")
    if p.kind == "cosine_power" and not (np.isfinite(p.exponent) and p.exponent > 0):
        raise RigError(source, f"{where}.exponent", f"must be a positive number, got {p.exponent!r}")
    if p.kind == "table":
        if p.angles_deg is None or p.values is None:
            raise RigError(source, where, "a table profile needs angles_deg and values")
        a, v = np.asarray(p.angles_deg), np.asarray(p.values)
        if len(a) < 2 or len(a) != len(v):
            raise RigError(source, f"{where}.values", f"needs >= 2 entries, as many as angles_deg ({len(a)}), got {len(v)}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(v))):
            raise RigError(source, where, "table contains NaN or inf")
        if a[0] != 0 or a[-1] > 90 or np.any(np.diff(a) <= 0):
            raise RigError(source, f"{where}.angles_deg", "must increase strictly from 0 to at most 90 degrees")
        if np.any(v < 0):
            raise RigError(source, f"{where}.values", "must be >= 0")


@dataclass
class LedArray:
    """A set of LEDs.

    Attributes:
        positions: ``(L, 3)`` float64, mm, world frame.
        normals: ``(L, 3)`` float64 unit emission normals, pointing into the box.
        intensities: ``(L,)`` float64 emitted intensity E_l (>= 0) in the rig's radiance units.
        profile: the angular profile Psi shared by all LEDs.
        layout: optional picture layout (``BoxLayout``) mapping each LED to a pixel.
    """

    positions: np.ndarray
    normals: np.ndarray
    intensities: np.ndarray
    profile: AngularProfile = field(default_factory=AngularProfile)
    layout: Any = None

    def __post_init__(self):
        self.positions = np.asarray(self.positions, dtype=np.float64)
        self.normals = np.asarray(self.normals, dtype=np.float64)
        self.intensities = np.broadcast_to(
            np.asarray(self.intensities, dtype=np.float64), (len(self.positions),)
        ).copy()
        validate_led_arrays(self.positions, self.normals, self.intensities, source=None)

    def __len__(self) -> int:
        return len(self.positions)

    def soa(self) -> dict[str, np.ndarray]:
        """Per-axis float32 arrays (structure of arrays) for the fast kernels."""
        p, n = self.positions.astype(np.float32), self.normals.astype(np.float32)
        return {
            "px": np.ascontiguousarray(p[:, 0]), "py": np.ascontiguousarray(p[:, 1]),
            "pz": np.ascontiguousarray(p[:, 2]), "nx": np.ascontiguousarray(n[:, 0]),
            "ny": np.ascontiguousarray(n[:, 1]), "nz": np.ascontiguousarray(n[:, 2]),
            "e": self.intensities.astype(np.float32),
        }


def validate_led_arrays(positions, normals, intensities, source, where: str = "leds") -> None:
    """Raise ``RigError`` naming the field if the LED arrays are malformed."""
    if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) == 0:
        raise RigError(source, f"{where}.positions", f"expected shape (L, 3) with L >= 1, got {positions.shape}")
    if normals.shape != positions.shape:
        raise RigError(source, f"{where}.normals", f"expected shape {positions.shape}, got {normals.shape}")
    if intensities.shape != (len(positions),):
        raise RigError(source, f"{where}.intensities", f"expected shape ({len(positions)},), got {intensities.shape}")
    for name, arr in (("positions", positions), ("normals", normals), ("intensities", intensities)):
        bad = ~np.isfinite(arr)
        if bad.any():
            idx = int(np.argwhere(bad.reshape(len(positions), -1).any(axis=1))[0, 0])
            raise RigError(source, f"{where}.{name}", f"NaN or inf (first at LED {idx})")
    norm = np.linalg.norm(normals, axis=1)
    off = np.abs(norm - 1.0) > 1e-6
    if off.any():
        idx = int(np.argmax(off))
        raise RigError(source, f"{where}.normals", f"not unit length (LED {idx} has |n| = {norm[idx]:.6g})")
    if (intensities < 0).any():
        idx = int(np.argmax(intensities < 0))
        raise RigError(source, f"{where}.intensities", f"negative (LED {idx}: {intensities[idx]:g})")
