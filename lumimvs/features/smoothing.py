"""Masked Gaussian smoothing of per-pixel measurements, before the network.

A photo's own noise (a camera's shot noise, a path tracer's Monte-Carlo noise) is amplified by the
pos - neg rebuild, and the network's features react to it non-linearly, so the stereo's window
does not average it away. Smoothing the measurements over a pixel or two of the object (never
across its silhouette: a normalised convolution with the mask) trades a little resolution, which
the PatchMatch window gives up anyway, for that noise. Measurements: docs/results.md, "Noise or
physics, and smoothing the measurements" and "24 views, and smoothing when the photos are noisy".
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


#: Second-difference kernel: zero on constant and linear fields, so shading and slow texture do not
#: count as noise; on white noise its response has 6 times the noise's standard deviation.
_SECOND_DIFFERENCE = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


def relative_noise(x: np.ndarray, mask: np.ndarray) -> float:
    """Median relative pixel-to-pixel noise of the vector field ``x`` ``(H, W, ...)`` over ``mask``.

    Per pixel whose 3 x 3 neighbourhood lies on the mask: ``|N * x| / (6 |x|)`` with ``N`` the
    second-difference kernel applied per component and ``|.|`` the vector norm; for a smooth field
    times independent ``N(1, s)`` noise per component this is about ``s``. The median over pixels
    ignores the few that straddle a shadow edge or a highlight. NaN when no pixel qualifies."""
    flat = x.reshape(x.shape[:2] + (-1,)).astype(np.float32)
    inner = ndimage.binary_erosion(mask, np.ones((3, 3), bool), border_value=0)
    if not inner.any():
        return float("nan")
    resp = np.stack([ndimage.convolve(flat[..., c], _SECOND_DIFFERENCE, mode="nearest")
                     for c in range(flat.shape[-1])], -1)[inner]
    norm = np.linalg.norm(flat[inner], axis=-1)
    ok = norm > 0
    return float(np.median(np.linalg.norm(resp[ok], axis=-1) / (6.0 * norm[ok])))


#: ``measurement_blur = "auto"`` smooths by this many pixels when the noise is above
#: ``AUTO_BLUR_NOISE``: the setting and the threshold measured on independent photos in
#: docs/results.md, "24 views, and smoothing when the photos are noisy".
AUTO_BLUR_SIGMA = 1.0
AUTO_BLUR_NOISE = 0.03


def auto_blur(views: list[tuple[np.ndarray, np.ndarray]]) -> dict:
    """The smoothing for measurements ``(H, W, ...)`` with masks ``(H, W)`` of a few views:
    ``{"sigma": px, "noise": median relative noise over the views, "threshold": ...}``."""
    levels = [relative_noise(x, m) for x, m in views]
    noise = float(np.nanmedian(levels)) if not all(np.isnan(levels)) else float("nan")
    sigma = AUTO_BLUR_SIGMA if noise > AUTO_BLUR_NOISE else 0.0
    return {"sigma": sigma, "noise": round(noise, 5), "per_view": [round(x, 5) for x in levels],
            "threshold": AUTO_BLUR_NOISE}
