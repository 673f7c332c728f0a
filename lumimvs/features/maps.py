"""A feature stage's maps, written and read: the one layout every source's features share.

``REC/features/NN.npy`` (``(H, W, C)`` float32, 0 off the mask), ``REC/features/NN.png`` (the first
three channels as colour, one scale for all views, for people), ``REC/masks/NN.png`` (8-bit) and,
when the features were reduced, ``REC/features/pca.json``. The stage's ``config.json`` is its
caller's, written after these (it marks the stage finished).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from lumimvs.features.pca import PCA
from lumimvs.io.files import atomic_path, load_npy
from lumimvs.io.images import read_image, write_png


def preview(path: Path, fmap: np.ndarray, mask: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    """First three channels mapped to [0, 1] by fixed per-channel ranges (same colours in all views)."""
    k = min(3, fmap.shape[2])
    img = np.zeros(mask.shape + (3,), np.float32)
    img[..., :k] = np.clip((fmap[..., :k] - lo[:k]) / np.maximum(hi[:k] - lo[:k], 1e-12), 0, 1)
    if k == 1:
        img[..., 1] = img[..., 2] = img[..., 0]
    img[~mask] = 0
    write_png(path, (img * 255 + 0.5).astype(np.uint8))


def write_feature_maps(rec: Path, per_view: list[np.ndarray], masks: list[np.ndarray], pca: PCA | None) -> dict:
    """Write view ``v``'s features ``per_view[v]`` ``(N_v, C)`` (its mask's pixels in row-major
    order) as the maps of ``rec``; returns ``{"channels": C, "pixels": sum N_v}``."""
    fdir, mdir = rec / "features", rec / "masks"
    fdir.mkdir(parents=True, exist_ok=True)
    mdir.mkdir(parents=True, exist_ok=True)
    if pca is not None:
        pca.save(fdir / "pca.json")
    allf = np.concatenate(per_view)
    lo, hi = np.percentile(allf, 1, axis=0), np.percentile(allf, 99, axis=0)
    for v, (f, mask) in enumerate(zip(per_view, masks)):
        fmap = np.zeros(mask.shape + (allf.shape[1],), np.float32)
        fmap[mask] = f
        with atomic_path(fdir / f"{v:02d}.npy") as tmp:
            np.save(tmp, fmap)
        preview(fdir / f"{v:02d}.png", fmap, mask, lo, hi)
        write_png(mdir / f"{v:02d}.png", mask.astype(np.uint8) * 255)
    return {"channels": int(allf.shape[1]), "pixels": int(len(allf))}


def load_feature_maps(rec: Path, num_views: int, device) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """``REC/features/NN.npy`` as ``(C, H, W)`` tensors and ``REC/masks/NN.png`` as bool ``(H, W)``."""
    images = [torch.from_numpy(load_npy(rec / "features" / f"{v:02d}.npy", ndim=3)).permute(2, 0, 1).contiguous().to(device)
              for v in range(num_views)]
    masks = [torch.from_numpy(read_image(rec / "masks" / f"{v:02d}.png") > 127).to(device) for v in range(num_views)]
    return images, masks
