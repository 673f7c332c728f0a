import numpy as np
import pytest

from lumimvs.features.smoothing import masked_gaussian


def reference(x, mask, sigma, truncate=3.0):
    """Per pixel, the Gaussian-weighted mean of the masked pixels within the kernel radius."""
    r = int(truncate * sigma + 0.5)
    out = x.astype(np.float64).copy()
    H, W = mask.shape
    for i, j in zip(*np.nonzero(mask)):
        num, den = 0.0, 0.0
        for di in range(-r, r + 1):
            for dj in range(-r, r + 1):
                a, b = i + di, j + dj
                if 0 <= a < H and 0 <= b < W and mask[a, b]:
                    w = np.exp(-(di * di + dj * dj) / (2 * sigma * sigma))
                    num, den = num + w * x[a, b], den + w
        out[i, j] = num / den
    return out


def test_against_the_slow_reference():
    rng = np.random.default_rng(3)
    x = rng.random((23, 17, 2, 3)).astype(np.float32)
    yy, xx = np.mgrid[:23, :17]
    mask = (yy - 11) ** 2 + (xx - 6) ** 2 < 60  # touches the image's left edge
    mask[0, 16] = True                           # an isolated pixel keeps its own value
    got = masked_gaussian(x, mask, 1.3)
    want = reference(x, mask, 1.3)
    np.testing.assert_allclose(got[mask], want[mask], rtol=2e-5, atol=1e-6)
    np.testing.assert_array_equal(got[~mask], x[~mask])
    np.testing.assert_allclose(got[0, 16], x[0, 16], rtol=1e-6)


def test_off_mask_values_do_not_leak_and_noise_falls_as_the_closed_form():
    rng = np.random.default_rng(4)
    mask = np.zeros((200, 200), bool)
    mask[:, :120] = True
    x = 1.0 + 0.1 * rng.standard_normal((200, 200, 1)).astype(np.float32)
    x[~mask] = 1e6
    sigma = 1.5
    y = masked_gaussian(x, mask, sigma)
    assert np.abs(y[mask] - 1.0).max() < 0.1   # no background in any masked pixel
    # white noise through a normalised Gaussian: variance x sum(w^2) / sum(w)^2 ~ 1 / (4 pi sigma^2)
    inner = y[10:-10, 10:100, 0]
    assert inner.std() == pytest.approx(0.1 / np.sqrt(4 * np.pi * sigma**2), rel=0.05)
    assert masked_gaussian(x, mask, 0.0) is x
