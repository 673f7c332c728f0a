import numpy as np
import pytest

from lumimvs.features.smoothing import AUTO_BLUR_NOISE, AUTO_BLUR_SIGMA, auto_blur, masked_gaussian, relative_noise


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


def _smooth_field(h=120, w=150, d=24, seed=5):
    """A smooth vector field: a linear ramp in every component plus a slow sine, all positive."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:h, :w].astype(np.float32)
    a, b = rng.uniform(-0.004, 0.004, (2, d)).astype(np.float32)
    base = rng.uniform(0.5, 1.5, d).astype(np.float32)
    return base + a * yy[..., None] + b * xx[..., None] + 0.1 * np.sin(xx / 25.0)[..., None]


@pytest.mark.parametrize("s", [0.01, 0.03, 0.1])
def test_relative_noise_recovers_the_noise_of_a_smooth_field(s):
    rng = np.random.default_rng(6)
    x = _smooth_field()
    mask = np.zeros(x.shape[:2], bool)
    mask[5:-5, 10:-20] = True
    noisy = x * rng.normal(1.0, s, x.shape).astype(np.float32)
    noisy[~mask] = 1e3  # off the mask: never read
    assert relative_noise(noisy, mask) == pytest.approx(s, rel=0.05)


def test_relative_noise_ignores_smooth_shading_and_a_few_edges():
    x = _smooth_field()
    mask = np.ones(x.shape[:2], bool)
    assert relative_noise(x, mask) < 2e-3  # the sine's curvature is all that is left
    x[:, 70:] *= 0.3                       # a shadow edge: 2 of 150 columns respond
    assert relative_noise(x, mask) < 2e-3
    assert np.isnan(relative_noise(x, np.eye(*mask.shape, dtype=bool)))  # no 3 x 3 block on the mask


def test_auto_blur_smooths_only_noisy_measurements():
    rng = np.random.default_rng(7)
    x = _smooth_field()
    mask = np.ones(x.shape[:2], bool)
    quiet = x * rng.normal(1.0, AUTO_BLUR_NOISE / 2, x.shape).astype(np.float32)
    loud = x * rng.normal(1.0, AUTO_BLUR_NOISE * 2, x.shape).astype(np.float32)
    assert auto_blur([(quiet, mask)])["sigma"] == 0.0
    found = auto_blur([(loud, mask), (loud[::-1], mask)])
    assert found["sigma"] == AUTO_BLUR_SIGMA and found["noise"] == pytest.approx(2 * AUTO_BLUR_NOISE, rel=0.05)
    assert len(found["per_view"]) == 2
