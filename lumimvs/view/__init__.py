"""``lumimvs view``: an interactive look at a reconstruction or a capture in the rerun viewer.

``scene.py`` gathers what there is to see (cameras, photos, feature previews, depth and normal
maps, the fused cloud coloured by its error when the capture has ground truth, the mesh) as plain
arrays; ``record.py`` turns that into a rerun recording (saved as ``.rrd``, or shown live).
"""

from lumimvs.view.scene import Scene, load_scene

__all__ = ["Scene", "load_scene"]
