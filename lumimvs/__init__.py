"""lumimvs: learned photometric feature transform and multi-channel PatchMatch stereo for lightstages.

The system of Kang et al., "Learning Efficient Photometric Feature Transform for Multi-view
Stereo" (ICCV 2021). Conventions (units, frames, shapes) are in ``docs/conventions.md``.
"""

__version__ = "0.1.0"
