"""``albedo-normal``: diffuse albedo + object-frame normal by photometric stereo from the face photos.

Six channels (three for a grey object's albedo carry about one channel of information), reduced by
the same PCA as the learned features to ``pca_components``: the MVS then sees as many channels as
for the features and runs the 4-channel fast kernel (the timings and accuracies of 6 against 4
channels are in docs/results.md).
"""

from __future__ import annotations

from lumimvs.baselines.albedo_normal import albedo_normal_image
from lumimvs.features.registry import ImageMethod, register


@register
class AlbedoNormal(ImageMethod):
    """Photometric-stereo albedo and normal; computed from photos, so NCC only."""

    name = "albedo-normal"

    def image(self, capture, view, mask):
        return albedo_normal_image(capture, view, mask)
