"""Photos on disk: 8- and 16-bit PNG (grey or RGB, bit-exact through pypng) and float32 TIFF.

In memory an image is ``(H, W)`` (grey) or ``(H, W, C)`` with C = 3 (RGB); PNGs keep their integer
dtype (uint8 / uint16), TIFFs are float32. Pillow is not used for 16-bit RGB, which it cannot write.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import png

from lumimvs.errors import FormatError
from lumimvs.io.files import atomic_path

PNG_SUFFIXES = (".png",)
TIFF_SUFFIXES = (".tif", ".tiff")


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write a uint8 or uint16 ``(H, W)`` / ``(H, W, 3)`` image as PNG of that bit depth, atomically."""
    image = np.asarray(image)
    if image.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG needs uint8 or uint16 pixels, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"expected (H, W) or (H, W, 3), got shape {image.shape}")
    h, w = image.shape[:2]
    grey = image.ndim == 2
    writer = png.Writer(width=w, height=h, greyscale=grey, bitdepth=8 * image.dtype.itemsize)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        writer.write(f, image.reshape(h, -1))
    return Path(path)


def read_png(path: str | Path) -> np.ndarray:
    """Read an 8- or 16-bit grey or RGB PNG exactly: uint8 / uint16 ``(H, W)`` or ``(H, W, 3)``."""
    path = Path(path)
    try:
        width, height, rows, info = png.Reader(filename=str(path)).read()
        depth = info["bitdepth"]
        dtype = np.uint16 if depth > 8 else np.uint8
        data = np.vstack([np.asarray(r, dtype=dtype) for r in rows])
    except (OSError, png.Error, ValueError) as e:
        raise FormatError(path, None, f"not a readable PNG ({e})") from None
    if info.get("alpha") or info.get("palette"):
        raise FormatError(path, None, "PNG with alpha or a palette is not a photo; save grey or RGB")
    if depth not in (8, 16):
        raise FormatError(path, None, f"{depth}-bit PNG; photos must be 8- or 16-bit")
    planes = info["planes"]
    return data.reshape(height, width) if planes == 1 else data.reshape(height, width, planes)


def write_tiff(path: str | Path, image: np.ndarray) -> Path:
    """Write a float32 ``(H, W)`` / ``(H, W, C)`` image as TIFF, atomically."""
    import tifffile

    image = np.asarray(image, dtype=np.float32)
    photometric = "rgb" if image.ndim == 3 and image.shape[2] == 3 else "minisblack"
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, image, photometric=photometric)
    return Path(path)


def read_tiff(path: str | Path) -> np.ndarray:
    import tifffile

    path = Path(path)
    try:
        img = tifffile.imread(path)
    except Exception as e:  # tifffile raises several types for a bad file
        raise FormatError(path, None, f"not a readable TIFF ({e})") from None
    if img.dtype != np.float32:
        raise FormatError(path, None, f"expected float32 TIFF, got {img.dtype}")
    return img


def read_image(path: str | Path) -> np.ndarray:
    """Read a photo by suffix (PNG or TIFF); a missing file is a ``FormatError`` naming it."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, "no such file")
    if path.suffix.lower() in PNG_SUFFIXES:
        return read_png(path)
    if path.suffix.lower() in TIFF_SUFFIXES:
        return read_tiff(path)
    raise FormatError(path, None, "unknown image type (use .png, .tif or .tiff)")


def write_image(path: str | Path, image: np.ndarray) -> Path:
    path = Path(path)
    if path.suffix.lower() in PNG_SUFFIXES:
        return write_png(path, image)
    if path.suffix.lower() in TIFF_SUFFIXES:
        return write_tiff(path, image)
    raise ValueError(f"{path}: unknown image type (use .png, .tif or .tiff)")
