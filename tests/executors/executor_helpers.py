"""What the executor tests compare: the reconstruction options and the output bytes."""

import hashlib
from pathlib import Path

#: PatchMatch options of every reconstruction here (small and fast; fusion still finds hundreds of points).
PM_ARGS = ["--method", "fullon", "--window-radius", "3", "--iterations", "2", "--geom-iterations", "1"]


def pm_config():
    from lumimvs.features.transform import FeatureConfig
    from lumimvs.mvs.patchmatch import PatchMatchConfig
    from lumimvs.pipeline import ReconstructConfig

    return ReconstructConfig(features=FeatureConfig(method="fullon"),
                             patchmatch=PatchMatchConfig(window_radius=3, num_iterations=2, geom_num_iterations=1))


def outputs(rec: Path) -> dict[str, str]:
    """SHA-256 of every map, preview, feature map and point cloud of a reconstruction, by relative path."""
    files = [p for p in sorted(Path(rec).rglob("*")) if p.is_file() and p.suffix in (".npy", ".bin", ".png", ".ply")]
    return {str(p.relative_to(rec)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}
