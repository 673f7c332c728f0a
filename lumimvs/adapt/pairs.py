"""Confident correspondences from a reconstruction: fused points seen consistently in several views.

A fused point ``X`` is seen consistently by view ``v`` when, projected with the capture's camera
(``pipeline.cams_from_object``), it falls on a pixel whose ``(2r + 1)^2`` window lies in the mask
and has depths everywhere without a depth step (away from object and depth edges), whose depth is
within ``depth_tolerance`` pixel footprints of ``X``'s depth (the depth map puts a surface there,
not an occluder in front), and ``X``'s normal faces the camera within ``max_view_angle``. Points
seen so by at least ``min_views`` views are confident; their measurements at those pixels, read
from the capture as ``features.transform`` reads them, are the positive pairs of the fine-tune.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from lumimvs.adapt.config import AdaptConfig
from lumimvs.errors import FormatError
from lumimvs.io.images import read_image
from lumimvs.io.ply import read_points_ply
from lumimvs.mvs.maps import read_maps


@dataclass
class Correspondences:
    """Per fused point and view: whether the view sees it consistently, and at which pixel."""

    xyz: np.ndarray
    """``(P, 3)`` object-frame points (mm)."""
    ok: np.ndarray
    """``(P, V)`` bool: view ``v`` sees point ``p`` consistently."""
    rows: np.ndarray
    """``(P, V)`` int: the pixel row of the point in each view (-1 outside the image)."""
    cols: np.ndarray
    """``(P, V)`` int: the pixel column."""
    footprint: np.ndarray
    """``(P,)`` mm: the point's smallest pixel footprint over its views (camera z / focal length)."""

    @property
    def views_per_point(self) -> np.ndarray:
        return self.ok.sum(axis=1)

    def take(self, idx: np.ndarray) -> Correspondences:
        return Correspondences(self.xyz[idx], self.ok[idx], self.rows[idx], self.cols[idx], self.footprint[idx])


def select_confident(xyz: np.ndarray, normals: np.ndarray | None, depths, masks, K: np.ndarray, cams,
                     cfg: AdaptConfig) -> Correspondences:
    """The consistent views of every point (module docstring) and, of them, the confident points only.

    ``depths``: per view ``(H, W)`` camera-z depth maps (0 = none); ``masks``: per view ``(H, W)``
    bool; ``cams``: per view ``(4, 4)`` object -> camera; ``normals``: ``(P, 3)`` or ``None`` (no
    angle test)."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    P, V = len(xyz), len(depths)
    H, W = np.asarray(depths[0]).shape
    r = cfg.edge_radius
    size = 2 * r + 1
    fx, fy, s, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
    cos_max = np.cos(np.radians(cfg.max_view_angle))
    ok = np.zeros((P, V), bool)
    rows = np.full((P, V), -1, np.int64)
    cols = np.full((P, V), -1, np.int64)
    foot = np.full(P, np.inf)
    for v in range(V):
        D = np.asarray(depths[v], np.float64)
        valid = (D > 0) & np.asarray(masks[v], bool)
        inner = ndimage.minimum_filter(valid.astype(np.uint8), size=size, mode="constant", cval=0).astype(bool)
        big = np.where(valid, D, -np.inf)
        small = np.where(valid, D, np.inf)
        dmax = ndimage.maximum_filter(big, size=size, mode="constant", cval=-np.inf)
        dmin = ndimage.minimum_filter(small, size=size, mode="constant", cval=np.inf)
        R, t = cams[v][:3, :3], cams[v][:3, 3]
        Xc = xyz @ R.T + t
        z = Xc[:, 2]
        front = z > 1e-9
        zs = np.where(front, z, 1.0)
        u = (fx * Xc[:, 0] + s * Xc[:, 1]) / zs + cx
        w = fy * Xc[:, 1] / zs + cy
        c = np.floor(u + 0.5).astype(np.int64)  # pixel centres at integers; coordinates >= 0 here
        rr = np.floor(w + 0.5).astype(np.int64)
        inside = front & (c >= 0) & (c < W) & (rr >= 0) & (rr < H)
        cc, rc = np.where(inside, c, 0), np.where(inside, rr, 0)
        fp = zs / fx
        d = D[rc, cc]
        good = inside & inner[rc, cc] & (np.abs(d - z) <= cfg.depth_tolerance * fp)
        step = cfg.edge_slope * fp * max(r, 1)
        good &= (dmax[rc, cc] - d <= step) & (d - dmin[rc, cc] <= step)
        if normals is not None:
            centre = -R.T @ t  # the camera centre in the object frame
            to_cam = centre - xyz
            to_cam /= np.maximum(np.linalg.norm(to_cam, axis=1, keepdims=True), 1e-12)
            good &= np.einsum("ij,ij->i", np.asarray(normals, np.float64), to_cam) >= cos_max
        ok[:, v] = good
        rows[:, v] = np.where(inside, rr, -1)
        cols[:, v] = np.where(inside, c, -1)
        foot = np.where(good, np.minimum(foot, fp), foot)
    keep = np.flatnonzero(ok.sum(axis=1) >= cfg.min_views)
    return Correspondences(xyz, ok, rows, cols, foot).take(keep)


def final_maps_dir(rec: Path) -> Path:
    """Where a reconstruction's final depth maps are (``REC/mvs``, or ``REC/mvs/photometric`` without the geometric pass)."""
    doc = json.loads((rec / "reconstruct.json").read_text())
    return rec / "mvs" if doc.get("patchmatch", {}).get("geom_consistency", True) else rec / "mvs" / "photometric"


def from_reconstruction(rec: str | Path, capture, cams, cfg: AdaptConfig) -> Correspondences:
    """The confident correspondences of a finished reconstruction folder (``points.ply``, its final
    depth maps and masks) of ``capture``."""
    rec = Path(rec)
    if not (rec / "reconstruct.json").is_file():
        raise FormatError(rec / "reconstruct.json", None, "no such file (the reconstruction is not finished)")
    xyz, normals = read_points_ply(rec / "points.ply")
    maps_dir = final_maps_dir(rec)
    depths = [read_maps(maps_dir, f"{v:02d}")[0] for v in range(capture.num_views)]
    masks = [read_image(rec / "masks" / f"{v:02d}.png") > 127 for v in range(capture.num_views)]
    return select_confident(xyz, normals, depths, masks, capture.rig.camera.K, cams, cfg)


def subsample(corr: Correspondences, n: int, seed: int) -> Correspondences:
    """At most ``n`` points (a seeded choice, in their original order)."""
    if len(corr.xyz) <= n:
        return corr
    idx = np.sort(np.random.default_rng([seed, 0xADA]).choice(len(corr.xyz), n, replace=False))
    return corr.take(idx)


def heldout_mask(xyz: np.ndarray, share: float, cell: float, seed: int) -> np.ndarray:
    """``(P,)`` bool: the points in a seeded random ``share`` of the ``cell``-mm cells they occupy."""
    if len(xyz) == 0:
        return np.zeros(0, bool)
    cells = np.floor(np.asarray(xyz) / cell).astype(np.int64)
    _, inverse = np.unique(cells, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    draw = np.random.default_rng([seed, 0x4E1D]).random(int(inverse.max()) + 1)
    return draw[inverse] < share


def gather_measurements(capture, corr: Correspondences, progress: bool = False, blur: float = 0.0) -> np.ndarray:
    """``(P, V, C, m)`` float32: each point's measurements at its pixel in every consistent view (0
    elsewhere), from ``capture.measurements(v, "model")`` smoothed by ``blur`` px over the object
    (``features.smoothing``): the measurements ``features.transform`` runs the network on."""
    from lumimvs.features.smoothing import masked_gaussian
    from lumimvs.features.transform import view_mask

    P, V = corr.ok.shape
    out = None
    for v in range(V):
        idx = np.flatnonzero(corr.ok[:, v])
        if len(idx) == 0:
            continue
        meas = capture.measurements(v, "model")  # (H, W, C, m)
        if blur > 0:
            meas = masked_gaussian(meas, view_mask(capture, v), blur)
        if out is None:
            out = np.zeros((P, V) + meas.shape[2:], np.float32)
        out[idx, v] = meas[corr.rows[idx, v], corr.cols[idx, v]]
    if out is None:
        out = np.zeros((P, V, capture.image.channels, 1), np.float32)
    return out
