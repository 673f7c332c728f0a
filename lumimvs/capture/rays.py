"""Camera rays cast at the turned object, and what a view's rendering returns: shared by both
renderers (``simulate.render_view`` and ``mitsuba_render.render_view``), so that captures from
either have the same mask, depth and normals."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lumimvs.rig import Rig, rotation_z


@dataclass
class ViewRender:
    """Radiance photos and ground truth of one view (before exposure and noise)."""

    photos: np.ndarray   # (H, W, 3, n_photos) float32 radiance
    mask: np.ndarray     # (H, W) bool: the centre ray hits the object
    depth: np.ndarray    # (H, W) float32 camera-z depth, mm (0 outside the mask)
    normal: np.ndarray   # (H, W, 3) float32 object-frame shading normal
    n_samples: int = 0   # surface samples shaded (centre rays + edge sub-pixel rays)


def ray_grid(rig: Rig, pixels: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """Object-frame origins and directions of rays through pixel coordinates ``(N, 2)``."""
    o, d = rig.camera.pixel_rays(pixels)
    R = rotation_z(theta)
    return np.broadcast_to(R.T @ o, d.shape).copy(), d @ R  # R^T applied to row vectors


@dataclass
class CentreRays:
    """The centre rays of every ``stride``-th pixel of a view and where they hit the object."""

    pixels: np.ndarray     # (N, 2) float64 pixel coordinates (x, y), row by row
    shape: tuple[int, int]  # the grid's (rows, columns)
    points: np.ndarray     # (n, 3) object-frame hit points
    ray: np.ndarray        # (n,) index into ``pixels`` of each hit
    tri: np.ndarray        # (n,) triangle hit


def cast_centre_rays(scene, rig: Rig, theta: float, stride: int = 1) -> CentreRays:
    """Cast the centre ray of every ``stride``-th pixel at ``scene`` turned to ``theta`` (first hits)."""
    H, Wd = rig.camera.height, rig.camera.width
    vv, uu = np.mgrid[0:H:stride, 0:Wd:stride]
    pix = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64)
    o, d = ray_grid(rig, pix, theta)
    locs, ray_i, tri_i = scene.mesh.ray.intersects_location(o, d, multiple_hits=False)
    return CentreRays(pix, uu.shape, locs, ray_i, tri_i)


def centre_ground_truth(scene, rig: Rig, theta: float, rays: CentreRays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mask ``(h, w)`` bool, camera-z depth ``(h, w)`` float32 (mm, 0 off the object) and object-frame
    shading normals ``(h, w, 3)`` float32 of the centre rays: the ground truth of a view."""
    n = len(rays.pixels)
    mask = np.zeros(n, bool)
    mask[rays.ray] = True
    depth = np.zeros(n, np.float32)
    normal = np.zeros((n, 3), np.float32)
    n_c, _ = scene.surface_at(rays.points, rays.tri)
    x_world = rays.points @ rotation_z(theta).T
    depth[rays.ray] = (x_world @ rig.camera.cam_from_world[:3, :3].T + rig.camera.cam_from_world[:3, 3])[:, 2]
    normal[rays.ray] = n_c
    gh, gw = rays.shape
    return mask.reshape(gh, gw), depth.reshape(gh, gw), normal.reshape(gh, gw, 3)
