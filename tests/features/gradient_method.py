"""A feature method in one file, for the registry's tests: the grey full-on photo and its gradient
magnitude (two channels)."""

import numpy as np

from lumimvs.baselines.fullon import fullon_image
from lumimvs.features.registry import ImageMethod, register


@register
class GradientMagnitude(ImageMethod):
    """``[I, |grad I|]`` of the grey full-on photo ``I``."""

    name = "test-gradient"
    mean_sigma = 0.25  # a value no built-in method declares: the tests see it reach PatchMatch

    def image(self, capture, view, mask):
        grey = fullon_image(capture, view)[..., 0]
        gy, gx = np.gradient(grey)
        return np.stack([grey, np.hypot(gx, gy)], -1).astype(np.float32)
