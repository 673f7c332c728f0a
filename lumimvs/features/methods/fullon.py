"""``fullon``: the grey full-on photo, what ordinary MVS (COLMAP) matches."""

from __future__ import annotations

from lumimvs.baselines.fullon import fullon_image
from lumimvs.features.registry import ImageMethod, register


@register
class FullOn(ImageMethod):
    """The full-on photo; its values change with the view (highlights), so NCC only."""

    name = "fullon"

    def image(self, capture, view, mask):
        return fullon_image(capture, view)
