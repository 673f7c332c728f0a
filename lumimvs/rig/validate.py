"""Small validators for rig.json fields; each error names the file and the dotted field."""

from __future__ import annotations

import numpy as np

from lumimvs.errors import RigError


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
    except (TypeError, ValueError):
        raise RigError(source, where, f"expected numbers of shape {shape}") from None
    if arr.ndim != len(shape) or any(s != -1 and s != a for s, a in zip(shape, arr.shape)):
        raise RigError(source, where, f"expected shape {tuple(shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise RigError(source, where, "contains NaN or inf")
    return arr


def number(x, source, where: str, positive: bool = False, nonnegative: bool = False) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x):
        raise RigError(source, where, f"expected a finite number, got {x!r}")
    if positive and x <= 0:
        raise RigError(source, where, f"must be > 0, got {x!r}")
    if nonnegative and x < 0:
        raise RigError(source, where, f"must be >= 0, got {x!r}")
    return float(x)


def positive_int(x, source, where: str) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x <= 0:
        raise RigError(source, where, f"expected a positive integer, got {x!r}")
    return int(x)
