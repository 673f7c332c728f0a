"""What one reconstruction driver reads of any data: the ``Source`` protocol.

``lumimvs.pipeline.reconstruct_source`` runs the stages every data set shares (PatchMatch, its
geometric pass, fusion, ``points.ply``) on anything that implements ``Source``: a lightstage capture
(``lumimvs.pipeline.CaptureSource``) and a DiLiGenT-MV object
(``lumimvs.datasets.reconstruct.DiligentSource``) do. A new data layout is a reader plus its
measurement, the images the stereo matches (docs/architecture.md, "A dataset").

The feature maps are the hand-over: ``write_features`` leaves ``REC/features/NN.npy`` (``(H, W, C)``
float32, 0 off the object) and ``REC/masks/NN.png`` (8-bit, non-zero on the object) and says what
they were made from; the driver reads them from there.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from lumimvs.mvs.patchmatch import PatchMatchConfig


@runtime_checkable
class Source(Protocol):
    """The views of one object, their cameras, and the measurement the stereo matches in them."""

    root: Path
    """The folder read (for messages)."""
    num_views: int
    """Views; a reconstruction needs at least two."""

    def write_features(self, rec: Path, overwrite: bool, progress: bool) -> dict:
        """Make (or reuse, refusing maps made from other inputs or settings unless ``overwrite``)
        ``REC/features/NN.npy`` and ``REC/masks/NN.png`` for every view. Returns their identity:
        the ``made_from`` (``lumimvs.io.provenance``) of the stages that read them."""
        ...

    def intrinsics(self) -> np.ndarray:
        """The ``(3, 3)`` pinhole matrix of every view; refuses (or warns about) a lens distortion
        the stereo does not model."""
        ...

    def cams_from_object(self) -> list[np.ndarray]:
        """Per view the ``(4, 4)`` object -> camera transform (mm)."""
        ...

    def patchmatch_config(self, pm: PatchMatchConfig) -> PatchMatchConfig:
        """``pm`` with what it leaves to the data filled in: the window-mean term of the measurement
        (``mean_sigma`` ``None``) and where the object can be (the working volume or depth range)."""
        ...

    def colour_images(self, rec: Path) -> list[np.ndarray]:
        """Per view an ``(H, W, 3)`` RGB image in [0, 1] for the points' colours."""
        ...
