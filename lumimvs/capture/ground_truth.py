"""The surface ground truth of a simulated capture: the mesh and its dense samples that at least two
views see (``gt/mesh.ply``, ``gt/samples.ply``), what completeness is measured against."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import trimesh

from lumimvs.capture.scenes import Scene
from lumimvs.io.files import atomic_path
from lumimvs.rig import Rig, rotation_z


def visible_samples(scene: Scene, rig: Rig, depths: dict[int, np.ndarray], spacing_mm: float) -> np.ndarray:
    """Dense surface samples (object frame) seen, unoccluded, by at least two views."""
    area = float(scene.mesh.area)
    n = int(min(2_000_000, area / spacing_mm**2))
    quiet = logging.getLogger("trimesh")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # it warns when the even sampling returns fewer points than asked: expected
    try:
        pts, _ = trimesh.sample.sample_surface_even(scene.mesh, n, radius=spacing_mm * 0.7, seed=0)
    finally:
        quiet.setLevel(level)
    count = np.zeros(len(pts), int)
    cam = rig.camera
    for v, depth in depths.items():
        R = rotation_z(rig.turntable.angles[v])
        uv, z = cam.project(pts @ R.T)
        ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (ui >= 0) & (ui < cam.width) & (vi >= 0) & (vi < cam.height) & (z > 0)
        dz = np.full(len(pts), np.inf)
        dz[inside] = np.abs(depth[vi[inside], ui[inside]] - z[inside])
        # visible: the depth map at its pixel is this surface (within a pixel footprint or two)
        footprint = z / cam.K[0, 0]
        count += (dz < np.maximum(0.5, 3 * footprint)).astype(int)
    return pts[count >= 2]


def _write_ply_points(path: Path, pts: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        trimesh.PointCloud(pts).export(tmp, file_type="ply")


def write_surface_ground_truth(scene: Scene, rig: Rig, gt: Path) -> None:
    """``gt/mesh.ply`` and ``gt/samples.ply`` (samples about half a pixel footprint apart, at least
    0.2 mm), from the depth maps already in ``gt/views/NN/depth.npy``."""
    # trimesh writes vertex normals only once something has computed them (rendering does, a
    # resumed capture with every view done does not): compute them, so the file never depends on that
    scene.mesh.vertex_normals  # noqa: B018
    with atomic_path(gt / "mesh.ply") as tmp:
        scene.mesh.export(tmp, file_type="ply")
    depths = {v: np.load(gt / "views" / f"{v:02d}" / "depth.npy") for v in range(rig.turntable.num_views)}
    footprint = float(np.linalg.norm(rig.camera.center) / rig.camera.K[0, 0])
    _write_ply_points(gt / "samples.ply", visible_samples(scene, rig, depths, max(0.2, footprint / 2)))
