import numpy as np
import pytest

from lumimvs.errors import FormatError
from lumimvs.io.images import read_image, write_image, write_png


@pytest.mark.parametrize("shape,dtype", [((37, 53, 3), np.uint16), ((37, 53), np.uint16), ((20, 11, 3), np.uint8),
                                          ((20, 11), np.uint8)])
def test_png_round_trip_is_bit_exact(shape, dtype, tmp_path, rng):
    img = rng.integers(0, np.iinfo(dtype).max + 1, size=shape, dtype=dtype)
    img.flat[0], img.flat[1] = 0, np.iinfo(dtype).max
    back = read_image(write_image(tmp_path / "x.png", img))
    assert back.dtype == dtype and back.shape == shape
    np.testing.assert_array_equal(back, img)


def test_16bit_png_is_really_16bit(tmp_path):
    # an independent decoder (Pillow) sees 16-bit samples: a grey 16-bit PNG opens as mode I;16 / I
    from PIL import Image

    img = np.arange(12 * 7, dtype=np.uint16).reshape(12, 7) * 700
    write_image(tmp_path / "g.png", img)
    with Image.open(tmp_path / "g.png") as im:
        assert im.mode in ("I;16", "I;16B", "I")
        np.testing.assert_array_equal(np.asarray(im).astype(np.uint16), img)


def test_tiff_float_round_trip(tmp_path, rng):
    img = rng.normal(size=(9, 8, 3)).astype(np.float32)
    np.testing.assert_array_equal(read_image(write_image(tmp_path / "x.tif", img)), img)


def test_bad_files(tmp_path):
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(FormatError, match="bad.png.*not a readable PNG"):
        read_image(tmp_path / "bad.png")
    with pytest.raises(FormatError, match="no such file"):
        read_image(tmp_path / "missing.png")
    with pytest.raises(FormatError, match="unknown image type"):
        (tmp_path / "x.jpg").write_bytes(b"")
        read_image(tmp_path / "x.jpg")


def test_png_agrees_with_pypng_both_ways(tmp_path, rng):
    # pypng, a pure-Python codec, is an independent reference for 16-bit RGB, which Pillow cannot write
    png = pytest.importorskip("png")
    img = rng.integers(0, 65536, size=(23, 31, 3), dtype=np.uint16)
    write_image(tmp_path / "ours.png", img)
    w, h, rows, info = png.Reader(filename=str(tmp_path / "ours.png")).read()
    assert (w, h, info["bitdepth"], info["planes"]) == (31, 23, 16, 3)
    np.testing.assert_array_equal(np.vstack([np.asarray(r, np.uint16) for r in rows]).reshape(23, 31, 3), img)
    with open(tmp_path / "theirs.png", "wb") as f:
        png.Writer(width=31, height=23, greyscale=False, bitdepth=16, compression=9).write(f, img.reshape(23, -1))
    np.testing.assert_array_equal(read_image(tmp_path / "theirs.png"), img)


def test_png_with_alpha_palette_or_cut_short_is_refused(tmp_path, rng):
    from PIL import Image

    Image.fromarray(rng.integers(0, 256, (8, 9, 4), dtype=np.uint8), "RGBA").save(tmp_path / "rgba.png")
    Image.fromarray(rng.integers(0, 256, (8, 9, 3), dtype=np.uint8)).convert("P").save(tmp_path / "pal.png")
    for name in ("rgba.png", "pal.png"):
        with pytest.raises(FormatError, match=f"{name}.*alpha or a palette"):
            read_image(tmp_path / name)
    data = (write_image(tmp_path / "ok.png", rng.integers(0, 65536, (40, 40, 3), dtype=np.uint16))).read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="cut.png.*not a readable PNG"):
        read_image(tmp_path / "cut.png")


def test_forged_png_header_is_refused_before_decoding(tmp_path, monkeypatch):
    import struct
    import zlib

    import imagecodecs

    from lumimvs.io.images import read_image, read_png

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", 100000, 100000, 16, 2, 0, 0, 0)  # 100000 x 100000 16-bit RGB: 56 GiB
    p = tmp_path / "huge.png"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 100)) + chunk(b"IEND", b""))

    def no_decode(*a, **k):
        raise AssertionError("decoded a PNG whose header is absurd")
    monkeypatch.setattr(imagecodecs, "png_decode", no_decode)
    with pytest.raises(FormatError, match=r"huge\.png.*100000 x 100000"):
        read_png(p)
    small = tmp_path / "small.png"
    monkeypatch.undo()
    write_png(small, np.zeros((12, 10), np.uint8))
    monkeypatch.setattr(imagecodecs, "png_decode", no_decode)
    with pytest.raises(FormatError, match=r"small\.png.*size 10x12, expected 128x94"):
        read_image(small, (128, 94))  # a capture's photo of the wrong size: refused from the header
