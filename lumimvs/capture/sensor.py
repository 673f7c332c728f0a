"""The simulated camera sensor: radiance -> stored pixel values (exposure, shot and read noise,
quantisation)."""

from __future__ import annotations

import numpy as np


def expose(radiance: np.ndarray, scale: float, cfg, rng: np.random.Generator) -> np.ndarray:
    """Radiance ``(H, W, 3)`` -> stored pixel values (uint8/uint16 PNG or float32 TIFF), with the
    ``noise``, ``full_well``, ``read_noise``, ``file_type`` and ``bit_depth`` of a ``SimulateConfig``."""
    v = radiance / np.float32(scale)
    if cfg.noise:
        e = np.maximum(v, 0) * cfg.full_well
        e = e + rng.normal(size=e.shape) * np.sqrt(e + cfg.read_noise**2)
        v = (e / cfg.full_well).astype(np.float32)
    if cfg.file_type == "tiff":
        return np.maximum(v, 0).astype(np.float32)
    vmax = 2**cfg.bit_depth - 1
    dtype = np.uint16 if cfg.bit_depth == 16 else np.uint8
    return np.round(np.clip(v, 0, 1) * vmax).astype(dtype)
