"""Writing and reading per-view PatchMatch maps: ``.npy``, COLMAP ``.bin`` and PNG previews.

Layout in ``out_dir`` for view name ``NN``:

- ``depth/NN.npy``: ``(H, W)`` float32 camera z in mm, 0 = no estimate;
- ``normal/NN.npy``: ``(H, W, 3)`` float32 unit normals in the camera frame (on-disk HWC layout);
- ``cost/NN.npy``: ``(H, W)`` float32 multi-view cost;
- ``colmap/depth_maps/NN.geometric.bin`` and ``colmap/normal_maps/NN.geometric.bin`` (optional);
- ``preview/NN_depth.png`` (turbo colour map over the valid depth range, black = none) and
  ``preview/NN_normal.png`` (``(n + 1) / 2`` as RGB).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lumimvs.errors import FormatError
from lumimvs.io.files import atomic_path


def _np(a) -> np.ndarray:
    if hasattr(a, "detach"):
        a = a.detach().cpu().numpy()
    return np.asarray(a)


def depth_preview(depth: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 turbo colour map of a depth map over its valid range (black = none)."""
    import matplotlib

    d = np.asarray(depth, np.float64)
    valid = d > 0
    out = np.zeros(d.shape + (3,), np.uint8)
    if valid.any():
        lo, hi = np.percentile(d[valid], [1, 99])
        x = np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1)
        rgb = matplotlib.colormaps["turbo"](x)[..., :3]
        out[valid] = (rgb[valid] * 255).round().astype(np.uint8)
    return out


def normal_preview(normal_hwc: np.ndarray) -> np.ndarray:
    n = np.asarray(normal_hwc, np.float64)
    valid = np.linalg.norm(n, axis=-1) > 0
    out = np.zeros(n.shape, np.uint8)
    out[valid] = ((n[valid] + 1) * 127.5).round().clip(0, 255).astype(np.uint8)
    return out


def _save_npy(path: Path, a: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        np.save(tmp, a)


def _save_png(path: Path, rgb: np.ndarray) -> None:
    from PIL import Image

    with atomic_path(path) as tmp:
        Image.fromarray(rgb).save(tmp)


def write_maps(out_dir: str | Path, name: str, depth, normal, cost=None, colmap: bool = True,
               previews: bool = True) -> dict[str, Path]:
    """Write one view's maps (``depth (H, W)``, ``normal (3, H, W)`` as returned by PatchMatch)."""
    from lumimvs.io.colmap import write_depth_map, write_normal_map

    out = Path(out_dir)
    d = _np(depth).astype(np.float32)
    n = _np(normal).astype(np.float32)
    if d.ndim != 2 or n.shape != (3,) + d.shape:
        raise FormatError(None, None, f"write_maps: expected depth (H, W) and normal (3, H, W), got {d.shape}, {n.shape}")
    paths = {"depth": out / "depth" / f"{name}.npy", "normal": out / "normal" / f"{name}.npy"}
    _save_npy(paths["depth"], d)
    _save_npy(paths["normal"], np.ascontiguousarray(np.moveaxis(n, 0, -1)))
    if cost is not None:
        paths["cost"] = out / "cost" / f"{name}.npy"
        _save_npy(paths["cost"], _np(cost).astype(np.float32))
    if colmap:
        paths["colmap_depth"] = write_depth_map(out / "colmap" / "depth_maps" / f"{name}.geometric.bin", d)
        paths["colmap_normal"] = write_normal_map(out / "colmap" / "normal_maps" / f"{name}.geometric.bin", n)
    if previews:
        paths["preview_depth"] = out / "preview" / f"{name}_depth.png"
        _save_png(paths["preview_depth"], depth_preview(d))
        paths["preview_normal"] = out / "preview" / f"{name}_normal.png"
        _save_png(paths["preview_normal"], normal_preview(np.moveaxis(n, 0, -1)))
    return paths


def read_maps(out_dir: str | Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(depth (H, W), normal (3, H, W))`` written by :func:`write_maps`."""
    out = Path(out_dir)
    dp, np_ = out / "depth" / f"{name}.npy", out / "normal" / f"{name}.npy"
    for p in (dp, np_):
        if not p.is_file():
            raise FormatError(p, None, "no such file (run PatchMatch for this view first)")
    d = np.load(dp)
    n = np.load(np_)
    if d.ndim != 2 or n.shape != d.shape + (3,):
        raise FormatError(np_, None, f"normal map shape {n.shape} does not match depth map {d.shape} x 3")
    return d, np.ascontiguousarray(np.moveaxis(n, -1, 0))
