"""Photos on disk: 8- and 16-bit PNG (grey or RGB, bit-exact through libpng) and float32 TIFF.

In memory an image is ``(H, W)`` (grey) or ``(H, W, C)`` with C = 3 (RGB); PNGs keep their integer
dtype (uint8 / uint16), TIFFs are float32. PNGs go through imagecodecs' libpng binding: Pillow
cannot write 16-bit RGB, and the pure-Python pypng took 0.14 s to write and 0.04 s to read one
512 x 375 16-bit RGB photo against 0.024 s and 0.012 s (a demo capture writes 552 of them).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import NamedTuple

import imagecodecs
import numpy as np

from lumimvs.errors import FormatError
from lumimvs.io.files import atomic_path

PNG_SUFFIXES = (".png",)
TIFF_SUFFIXES = (".tif", ".tiff")
PNG_LEVEL = 1
"""zlib level of written PNGs: 1 writes 6x faster than 6 for files ~8 % larger (16-bit photos)."""
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_PLANES = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # colour type -> samples per pixel (3: palette indices)
MAX_PIXELS = 1 << 27
"""Largest image read (134 M pixels, 0.8 GB as 16-bit RGB; the paper's sensor has 12 M): a header
claiming more is refused before any pixel is allocated."""


def _check_size(path: Path, width: int, height: int, expect_size) -> None:
    """Refuse an image whose header size is empty, absurd, or not ``expect_size`` ``(w, h)``,
    before decoding (a forged header would otherwise allocate its claimed size)."""
    if width < 1 or height < 1:
        raise FormatError(path, None, f"image header says {width} x {height} pixels (empty image)")
    if expect_size is not None and (width, height) != tuple(expect_size):
        raise FormatError(path, None, f"size {width}x{height}, expected {expect_size[0]}x{expect_size[1]}")
    if width * height > MAX_PIXELS:
        raise FormatError(path, None, f"image header says {width} x {height} pixels, more than the "
                          f"{MAX_PIXELS} this reader accepts (a corrupt or forged header?)")


class PngHeader(NamedTuple):
    width: int
    height: int
    bit_depth: int
    color_type: int
    """PNG colour type: 0 grey, 2 RGB, 3 palette, 4 grey + alpha, 6 RGB + alpha."""

    @property
    def planes(self) -> int:
        return _PNG_PLANES[self.color_type]


def png_header(path: str | Path) -> PngHeader:
    """Size, bit depth and colour type from a PNG's IHDR chunk, without decoding the pixels."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, "no such file")
    try:
        with open(path, "rb") as f:
            head = f.read(33)
    except OSError as e:
        raise FormatError(path, None, f"not readable ({e})") from None
    if len(head) < 33 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise FormatError(path, None, "not a readable PNG (no PNG signature and IHDR header)")
    w, h, depth, ctype = struct.unpack(">IIBB", head[16:26])
    if ctype not in _PNG_PLANES:
        raise FormatError(path, None, f"not a readable PNG (colour type {ctype})")
    return PngHeader(w, h, depth, ctype)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write a uint8 or uint16 ``(H, W)`` / ``(H, W, 3)`` image as PNG of that bit depth, atomically."""
    image = np.asarray(image)
    if image.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG needs uint8 or uint16 pixels, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"expected (H, W) or (H, W, 3), got shape {image.shape}")
    data = imagecodecs.png_encode(np.ascontiguousarray(image), level=PNG_LEVEL)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)
    return Path(path)


def read_png(path: str | Path, expect_size: tuple[int, int] | None = None) -> np.ndarray:
    """Read an 8- or 16-bit grey or RGB PNG exactly: uint8 / uint16 ``(H, W)`` or ``(H, W, 3)``.

    ``expect_size`` ``(w, h)``: refuse another size from the header, before decoding.
    """
    path = Path(path)
    head = png_header(path)
    _check_size(path, head.width, head.height, expect_size)
    if head.color_type in (3, 4, 6):
        raise FormatError(path, None, "PNG with alpha or a palette is not a photo; save grey or RGB")
    if head.bit_depth not in (8, 16):
        raise FormatError(path, None, f"{head.bit_depth}-bit PNG; photos must be 8- or 16-bit")
    try:
        data = imagecodecs.png_decode(path.read_bytes())
    except (OSError, imagecodecs.PngError, ValueError) as e:
        raise FormatError(path, None, f"not a readable PNG ({e})") from None
    if data.shape[:2] != (head.height, head.width):
        raise FormatError(path, None, f"not a readable PNG (decoded {data.shape}, header {head.width} x {head.height})")
    return data


def write_tiff(path: str | Path, image: np.ndarray) -> Path:
    """Write a float32 ``(H, W)`` / ``(H, W, C)`` image as TIFF, atomically."""
    import tifffile

    image = np.asarray(image, dtype=np.float32)
    photometric = "rgb" if image.ndim == 3 and image.shape[2] == 3 else "minisblack"
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, image, photometric=photometric)
    return Path(path)


def read_tiff(path: str | Path, expect_size: tuple[int, int] | None = None) -> np.ndarray:
    """Read a float32 TIFF; its size is checked from the header before the pixels are read."""
    import tifffile

    path = Path(path)
    try:
        with tifffile.TiffFile(path) as tf:
            shape = tuple(tf.series[0].shape) if tf.series else ()
            if len(shape) < 2:
                raise FormatError(path, None, f"not an image TIFF (shape {shape})")
            _check_size(path, int(shape[1]), int(shape[0]), expect_size)
            if int(np.prod(shape)) > 4 * MAX_PIXELS:
                raise FormatError(path, None, f"TIFF of shape {shape} is larger than this reader accepts")
            img = tf.asarray()
    except FormatError:
        raise
    except Exception as e:  # tifffile raises several types for a bad file
        raise FormatError(path, None, f"not a readable TIFF ({e})") from None
    if img.dtype != np.float32:
        raise FormatError(path, None, f"expected float32 TIFF, got {img.dtype}")
    return img


def read_image(path: str | Path, expect_size: tuple[int, int] | None = None) -> np.ndarray:
    """Read a photo by suffix (PNG or TIFF); a missing file is a ``FormatError`` naming it.

    ``expect_size`` ``(w, h)``: an image of another size (from its header) is refused before it is decoded.
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, "no such file")
    if path.suffix.lower() in PNG_SUFFIXES:
        return read_png(path, expect_size)
    if path.suffix.lower() in TIFF_SUFFIXES:
        return read_tiff(path, expect_size)
    raise FormatError(path, None, "unknown image type (use .png, .tif or .tiff)")


def write_image(path: str | Path, image: np.ndarray) -> Path:
    path = Path(path)
    if path.suffix.lower() in PNG_SUFFIXES:
        return write_png(path, image)
    if path.suffix.lower() in TIFF_SUFFIXES:
        return write_tiff(path, image)
    raise ValueError(f"{path}: unknown image type (use .png, .tif or .tiff)")
