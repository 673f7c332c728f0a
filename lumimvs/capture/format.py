"""The capture folder: photos of an object under lighting patterns at every turntable view.

Layout (documented in ``docs/formats.md``)::

    CAPTURE/
      capture.json          what was photographed and how to read it (below)
      rig.json              the rig (or capture.json embeds it)
      views/NN/PHOTO.png    one photo per pattern per view (8/16-bit PNG grey or RGB, or float32 .tif)
      views/NN/mask.png     optional object mask (8-bit grey, > 127 = object)
      gt/                   ground truth, simulated captures only

A photo's pixel value ``v`` becomes linear radiance ``decode(v / v_max) * scale`` (``decode`` is
the identity for ``linear`` and the sRGB curve for ``srgb``; ``v_max = 2^bits - 1``, 1 for float
TIFF), ``scale`` being the photo's exposure factor in ``capture.json``; the rig's
``radiometric_scale`` then maps radiance to lumitexel units. A *linear* pattern set rebuilds the
network's measurements as ``radiometric_scale * (scale_pos * B_pos - scale_neg * B_neg)``.

A PNG photo may instead be several exposures (``"exposures": [{"file", "scale"}, ...]``), merged
into one radiance image as it is read (``merge_exposures``: a hat-weighted mean, Debevec & Malik
1997 with a linear camera), so that an 8-bit camera covers a highlight and the dark side at once.

This module is where the format's names are imported from; they live in
``folder`` (``Capture``, ``PatternSet``, ``ImageInfo``, the names and keys of ``capture.json``),
``loader`` (``load_capture``), ``exposures`` (``decode``, ``merge_exposures``) and ``check``
(``check_capture``, ``CheckReport``).
"""

from lumimvs.capture.check import CheckReport, check_capture
from lumimvs.capture.exposures import decode, merge_exposures
from lumimvs.capture.folder import (
    CAPTURE_FORMAT,
    CAPTURE_JSON,
    CAPTURE_KEYS,
    CAPTURE_VERSION,
    EXPOSURE_KEYS,
    FILE_TYPES,
    IMAGE_KEYS,
    MASK_NAME,
    SET_KEYS,
    SET_KINDS,
    SET_SIZES,
    VIEW_KEYS,
    Capture,
    ImageInfo,
    PatternSet,
    check_photo_array,
)
from lumimvs.capture.loader import load_capture

__all__ = [
    "CAPTURE_FORMAT", "CAPTURE_JSON", "CAPTURE_KEYS", "CAPTURE_VERSION", "EXPOSURE_KEYS", "FILE_TYPES", "IMAGE_KEYS",
    "MASK_NAME", "SET_KEYS", "SET_KINDS", "SET_SIZES", "VIEW_KEYS",
    "Capture", "CheckReport", "ImageInfo", "PatternSet",
    "check_capture", "check_photo_array", "decode", "load_capture", "merge_exposures",
]
