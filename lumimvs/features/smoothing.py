"""Masked Gaussian smoothing of per-pixel measurements, before the network.

A photo's own noise (a camera's shot noise, a path tracer's Monte-Carlo noise) is amplified by the
pos - neg rebuild, and the network's features react to it non-linearly, so the stereo's window
does not average it away. Smoothing the measurements over a pixel or two of the object (never
across its silhouette: a normalised convolution with the mask) trades a little resolution, which
the PatchMatch window gives up anyway, for that noise. Measurements: docs/results.md, "Measurement
smoothing".
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def masked_gaussian(x: np.ndarray, mask: np.ndarray, sigma: float, truncate: float = 3.0) -> np.ndarray:
    """``x`` ``(H, W, ...)`` smoothed by a Gaussian of ``sigma`` px over the pixels of ``mask`` ``(H, W)``.

    Each masked pixel becomes the Gaussian-weighted mean of the masked pixels within ``truncate *
    sigma`` (pixels off the mask and off the image have no weight); pixels off the mask keep their
    value. ``sigma`` 0 returns ``x`` unchanged."""
    if sigma <= 0:
        return x
    if x.shape[:2] != mask.shape:
        raise ValueError(f"mask {mask.shape} does not match the image {x.shape[:2]}")
    m = mask.astype(np.float32)
    spatial = (sigma, sigma) + (0,) * (x.ndim - 2)
    mx = x.astype(np.float32) * m.reshape(m.shape + (1,) * (x.ndim - 2))
    num = ndimage.gaussian_filter(mx, spatial, mode="constant", cval=0.0, truncate=truncate)
    den = ndimage.gaussian_filter(m, sigma, mode="constant", cval=0.0, truncate=truncate)
    out = x.astype(np.float32, copy=True)
    out[mask] = num[mask] / den[mask].reshape((-1,) + (1,) * (x.ndim - 2))
    return out
