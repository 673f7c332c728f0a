"""Small validators for rig.json fields; each error names the file and the dotted field."""

from __future__ import annotations

import numpy as np

from lumimvs.errors import RigError


class RigWarning(UserWarning):
    """A rig that loads but looks unusual (dead LEDs, a camera that cuts off part of the working volume)."""


def require(d, keys, source, where: str) -> None:
    if not isinstance(d, dict):
        raise RigError(source, where, f"expected an object, got {type(d).__name__}")
    for k in keys:
        if k not in d:
            raise RigError(source, f"{where}.{k}" if where else k, "missing")


def matrix(x, shape, source, where: str) -> np.ndarray:
    """A finite float64 array of exactly ``shape`` (``-1`` matches any length)."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise RigError(source, where, f"expected numbers of shape {shape}") from None
    if arr.ndim != len(shape) or any(s != -1 and s != a for s, a in zip(shape, arr.shape)):
        raise RigError(source, where, f"expected shape {tuple(shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise RigError(source, where, "contains NaN or inf")
    return arr


def number(x, source, where: str, positive: bool = False, nonnegative: bool = False) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(float(x) if abs(x) < 1e308 else np.inf):
        raise RigError(source, where, f"expected a finite number, got {_short(x)}")
    if positive and x <= 0:
        raise RigError(source, where, f"must be > 0, got {x!r}")
    if nonnegative and x < 0:
        raise RigError(source, where, f"must be >= 0, got {x!r}")
    return float(x)


def positive_int(x, source, where: str, maximum: int | None = None) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x <= 0:
        raise RigError(source, where, f"expected a positive integer, got {_short(x)}")
    if maximum is not None and x > maximum:
        raise RigError(source, where, f"{_short(x)} is absurdly large (at most {maximum})")
    return int(x)


def _short(x) -> str:
    r = repr(x)
    return r if len(r) <= 60 else r[:57] + "..."


def unknown_keys(d, allowed, source, where: str, error=RigError) -> None:
    """Refuse keys of ``d`` outside ``allowed``: a misspelt optional key would otherwise be
    ignored silently and its default used. The error names the key and the closest allowed one."""
    import difflib

    if not isinstance(d, dict):
        return
    for k in d:
        if k in allowed:
            continue
        lower = {str(a).lower(): str(a) for a in allowed}
        close = difflib.get_close_matches(str(k).lower(), list(lower), n=1, cutoff=0.6)
        hint = f"; did you mean {lower[close[0]]!r}?" if close else f" (known: {', '.join(sorted(allowed))})"
        raise error(source, f"{where}.{k}" if where else str(k), f"unknown key{hint}")
