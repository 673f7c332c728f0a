"""Self-shadowing in the virtual lightstage: which LEDs a surface point sees, by rays from the point
towards cells of neighbouring LEDs (one ray per cell) through Embree."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from lumimvs.capture.scenes import Scene
from lumimvs.rig import Rig


def led_cells(rig: Rig, cell_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Group LEDs into cubic cells: ``(L,)`` cell index of each LED and ``(n_cells, 3)`` centroids."""
    if cell_mm <= 0:
        return np.arange(rig.n_leds), rig.leds.positions.copy()
    key = np.floor(rig.leds.positions / cell_mm).astype(np.int64)
    _, cell, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    cell = cell.reshape(-1)
    centroids = np.zeros((len(counts), 3))
    np.add.at(centroids, cell, rig.leds.positions)
    return cell, centroids / counts[:, None]


def intersects_any(ray, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """``ray.intersects_any`` split over the numba threads: Embree releases the GIL, so the parts run
    in parallel (measured: docs/results.md, "`lumimvs demo`")."""
    import numba

    k = min(numba.get_num_threads(), max(1, len(origins) // 10_000))
    if k <= 1:
        return ray.intersects_any(origins, directions)
    with ThreadPoolExecutor(k) as ex:
        hits = ex.map(ray.intersects_any, np.array_split(origins, k), np.array_split(directions, k))
        return np.concatenate(list(hits))


def shadow_visibility(scene: Scene, points: np.ndarray, geo_normals: np.ndarray, targets: np.ndarray,
                      max_rays: int = 2_000_000) -> np.ndarray:
    """``(P, T)`` float32: 1 where the segment from each object-frame point to each target is free.

    Targets below a point's geometric tangent plane are 0 (the surface itself blocks them).
    """
    P, T = len(points), len(targets)
    vis = np.zeros((P, T), dtype=np.float32)
    # the offset off the surface scales with each point's own coordinates, so it does not depend on the chunk
    origins = points + 1e-3 * geo_normals * np.maximum(1.0, np.abs(points).max(axis=1, keepdims=True))
    step = max(1, max_rays // max(T, 1))
    for s in range(0, P, step):
        o = origins[s:s + step]
        d = targets[None] - o[:, None]
        d /= np.linalg.norm(d, axis=2, keepdims=True)
        up = np.einsum("ptk,pk->pt", d, geo_normals[s:s + step]) > 0
        idx = np.flatnonzero(up)
        if len(idx):
            ro = np.repeat(o, T, axis=0)[idx]
            rd = d.reshape(-1, 3)[idx]
            # the object lies inside the LED box, so any hit along the ray is between point and LED
            blocked = intersects_any(scene.mesh.ray, ro, rd)
            block = vis[s:s + step].reshape(-1)
            block[idx] = (~blocked).astype(np.float32)
            vis[s:s + step] = block.reshape(-1, T)
    return vis
