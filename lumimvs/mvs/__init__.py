"""Multi-view stereo: multi-channel PatchMatch (``patchmatch``), fusion (``fusion``), slow references."""

from lumimvs.mvs.fusion import FusedPoints, FusionConfig, fuse
from lumimvs.mvs.patchmatch import (
    MAX_COST,
    PatchMatchConfig,
    PatchMatchResult,
    depth_range_from_volume,
    run_patchmatch,
    run_patchmatch_all,
    select_source_views,
)

__all__ = [
    "MAX_COST",
    "FusedPoints",
    "FusionConfig",
    "PatchMatchConfig",
    "PatchMatchResult",
    "depth_range_from_volume",
    "fuse",
    "run_patchmatch",
    "run_patchmatch_all",
    "select_source_views",
]
