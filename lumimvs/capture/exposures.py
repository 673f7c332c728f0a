"""Reading pixel values as radiance: the encoding's curve (``decode``) and the merge of several
exposures of one photo into one radiance image (``merge_exposures``: a hat-weighted mean, Debevec &
Malik 1997 with a linear camera), so that an 8-bit camera covers a highlight and the dark side at once.
"""

from __future__ import annotations

import numpy as np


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
