"""The full-on baseline: the photo under all LEDs on, as grey or RGB, the image ordinary MVS
(COLMAP on full-on photos in the paper's comparisons) matches."""

from __future__ import annotations

import numpy as np

from lumimvs.capture.format import Capture

# Rec. 709 luma weights of linear RGB: COLMAP converts photos to grey before matching
LUMA = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)


def fullon_image(capture: Capture, view: int, grey: bool = True) -> np.ndarray:
    """``(H, W, 1)`` grey (or ``(H, W, 3)``) full-on radiance of ``view``."""
    photo = capture.photos(view, "fullon")[0]
    if grey and photo.shape[-1] == 3:
        return (photo @ LUMA)[..., None]
    return photo
