"""``oracle``: view-invariant texture from a simulated capture's ground truth (the stereo's ceiling)."""

from __future__ import annotations

from lumimvs.baselines.oracle import oracle_image
from lumimvs.features.registry import VIEW_INVARIANT_MEAN_SIGMA, ImageMethod, register


@register
class Oracle(ImageMethod):
    """``sin`` of the true object coordinates: the same in every view by construction."""

    name = "oracle"
    mean_sigma = VIEW_INVARIANT_MEAN_SIGMA

    def image(self, capture, view, mask):
        return oracle_image(capture, view)
