"""Multi-view stereo: multi-channel PatchMatch (``patchmatch``), fusion (``fusion``), slow references."""

from lumimvs.mvs.fusion import FusedPoints, FusionConfig, fuse
from lumimvs.mvs.geometry import cams_from_object, depth_range_from_volume, select_source_views
from lumimvs.mvs.patchmatch import MAX_COST, PatchMatchConfig, PatchMatchResult, run_patchmatch, run_patchmatch_all

__all__ = [
    "MAX_COST",
    "FusedPoints",
    "FusionConfig",
    "PatchMatchConfig",
    "PatchMatchResult",
    "cams_from_object",
    "depth_range_from_volume",
    "fuse",
    "run_patchmatch",
    "run_patchmatch_all",
    "select_source_views",
]
