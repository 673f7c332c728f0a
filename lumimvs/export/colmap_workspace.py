"""``lumimvs export colmap``: a reconstruction as a COLMAP dense workspace (``docs/exports.md``).

The workspace holds what ``colmap stereo_fusion``, ``patch_match_stereo``, ``poisson_mesher`` and
``delaunay_mesher`` read, in the object frame (the frame of ``points.ply``) and mm:
``images/NN.png``, ``sparse/{cameras,images,points3D}.txt``, ``stereo/{depth,normal}_maps/NN.png.geometric.bin``
(lumimvs' final maps, bit for bit), ``stereo/patch-match.cfg`` (the source views lumimvs used),
``stereo/fusion.cfg``, ``fused.ply`` and ``fused.ply.vis`` (lumimvs' fused points and the views that
see them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lumimvs.export.source import colour_images, load_reconstruction
from lumimvs.io.colmap import project, write_dense_workspace
from lumimvs.io.files import atomic_folder, write_json_atomic


def _round_away(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def point_visibility(xyz, K, cams, depths, max_depth_error: float = 0.01) -> np.ndarray:
    """``(P, n)`` bool: view ``i`` sees point ``p`` when ``p`` projects into its image onto a pixel
    (rounded as COLMAP's fusion rounds) whose depth is within ``max_depth_error`` (relative) of the
    point's: the test fusion applies to the pixels it merges. Points that fusion made carry their
    views this way (``points.ply`` stores only how many)."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    out = np.zeros((len(xyz), len(cams)), bool)
    for i, (T, d) in enumerate(zip(cams, depths)):
        H, W = d.shape
        uv, z = project(K, T, xyz)
        c, r = _round_away(uv[:, 0]), _round_away(uv[:, 1])
        ok = (z > 0) & np.isfinite(c) & np.isfinite(r) & (c >= 0) & (c < W) & (r >= 0) & (r < H)
        idx = np.nonzero(ok)[0]
        dd = d[r[idx].astype(np.int64), c[idx].astype(np.int64)].astype(np.float64)
        good = (dd > 0) & (np.abs(z[idx] - dd) <= max_depth_error * np.maximum(dd, 1e-30))
        out[idx[good], i] = True
    return out


def export_colmap(rec: str | Path, out: str | Path, capture: str | Path | None = None, overwrite: bool = False) -> Path:
    """Write the COLMAP dense workspace of reconstruction ``rec`` to ``out``; returns ``out``."""
    from lumimvs.mvs.patchmatch import select_source_views

    r = load_reconstruction(rec, capture)
    out = Path(out)
    with atomic_folder(out, overwrite) as tmp:  # refuses an existing out before the work
        V, K, cams = r.num_views, r.K, r.cams
        depths = [r.depth(v) for v in range(V)]
        normals = [r.normal(v) for v in range(V)]
        pts = r.points()
        fusion = r.config.get("fusion") or {}
        vis = point_visibility(pts.xyz, K, cams, depths, float(fusion.get("max_depth_error", 0.01)))
        pm = r.config.get("patchmatch") or {}
        sources = None
        if "num_source_views" in pm:
            sources = [select_source_views(cams, v, int(pm["num_source_views"]), float(pm.get("min_triangulation_angle", 1.0)))
                       for v in range(V)]
        names = [f"{v:02d}.png" for v in range(V)]
        write_dense_workspace(tmp, K, cams, depths, normals, colour_images(r.capture), pts.xyz, suffix=r.map_kind,
                              names=names, sparse_visibility=vis, sparse_colors=pts.color,
                              fused=(pts.xyz, pts.normal, pts.color), fused_visibility=[np.nonzero(v)[0] for v in vis],
                              sources=sources)
        write_json_atomic(tmp / "lumimvs-export.json", {
            "format": "lumimvs.export-colmap", "version": 1, "reconstruction": str(Path(rec).resolve()),
            "capture": str(r.capture.root.resolve()), "maps": r.map_kind, "frame": "object", "units": "mm",
            "pixel_centres": "integer (COLMAP's dense convention; K unchanged)", "points": int(len(pts.xyz)),
            "sparse_points": int((vis.sum(1) >= 2).sum())})
    return out
