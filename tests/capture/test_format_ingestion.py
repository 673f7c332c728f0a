"""What real captures need from the reader: sRGB-encoded photos decoded to linear radiance, and
8-bit photos of several exposures merged into one radiance image (``capture.json``'s
``photos.NAME.exposures``), checked against formulas and an analytic scene written here."""

import json

import numpy as np
import pytest

from lumimvs.capture.format import Capture, ImageInfo, PatternSet, check_capture, load_capture
from lumimvs.errors import FormatError
from lumimvs.features.transform import ScreenedCapture
from lumimvs.io.images import read_image, write_image
from lumimvs.io.provenance import capture_identity
from lumimvs.rig import load_rig

EXPOSURES = (1.0, 4.0, 16.0)  # radiance = value * factor: the first exposure is the longest, it clips at radiance 1


def srgb_to_linear(c):
    """IEC 61966-2-1 in float64, written out per pixel, not vectorised like the reader's."""
    out = np.empty_like(c, dtype=np.float64)
    for i, x in np.ndenumerate(c):
        out[i] = x / 12.92 if x <= 0.04045 else ((x + 0.055) / 1.055) ** 2.4
    return out


def linear_to_srgb(x):
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.maximum(x, 0) ** (1 / 2.4) - 0.055)


@pytest.fixture
def rig():
    """The lite rig at 128 x 94 pixels."""
    return load_rig("lightstage-lite", 1 / 32)


def write_capture(root, rig, encoding, bit_depth, exposures=None, scale=2.5):
    """A two-view capture.json (one full-on PNG photo per view, no photos written yet); ``exposures``:
    the full-on photo as the exposure files ``fullon_e0, ..`` with these factors."""
    w, h = rig.camera.width, rig.camera.height
    views = [{"index": v, "theta": float(rig.turntable.angles[v]), "dir": f"views/{v:02d}", "mask": None} for v in (0, 1)]
    cap = Capture(root, rig, ImageInfo(w, h, 3, bit_depth, encoding, "png"), {"fullon": scale},
                  [PatternSet("fullon", "fullon", ["fullon"])], views)
    if exposures is not None:
        cap.exposures = {"fullon": [(f"fullon_e{i}", s) for i, s in enumerate(exposures)]}
        cap.photo_scale = {"fullon": max(exposures)}
    cap.save()
    return cap


def test_srgb_photos_decode_to_linear_radiance(tmp_path, rig):
    cap = write_capture(tmp_path, rig, "srgb", 8, scale=2.5)
    w, h = rig.camera.width, rig.camera.height
    rng = np.random.default_rng(3)
    raw = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    raw[0, :4, 0] = [0, 10, 128, 255]
    for v in (0, 1):
        write_image(cap.photo_path(v, "fullon"), raw)
    got = load_capture(tmp_path).photo(1, "fullon")
    assert got.dtype == np.float32 and got.shape == (h, w, 3)
    np.testing.assert_allclose(got, 2.5 * srgb_to_linear(raw / 255.0), rtol=2e-6, atol=1e-9)
    # published values of the curve: 10 -> 0.0030353 (linear toe), 128 -> 0.2158605, 255 -> 1
    np.testing.assert_allclose(got[0, :4, 0] / 2.5, [0.0, 0.0030353, 0.2158605, 1.0], rtol=1e-5, atol=1e-9)
    # the same file read as linear is a different radiance: the branch is taken
    d = json.loads((tmp_path / "capture.json").read_text())
    d["image"]["encoding"] = "linear"
    (tmp_path / "capture.json").write_text(json.dumps(d))
    np.testing.assert_allclose(load_capture(tmp_path).photo(1, "fullon"), 2.5 * raw / 255.0, rtol=1e-6)


def test_srgb_16_bit(tmp_path, rig):
    cap = write_capture(tmp_path, rig, "srgb", 16, scale=1.0)
    raw = np.random.default_rng(4).integers(0, 65536, (rig.camera.height, rig.camera.width, 3), dtype=np.uint16)
    for v in (0, 1):
        write_image(cap.photo_path(v, "fullon"), raw)
    np.testing.assert_allclose(load_capture(tmp_path).photo(0, "fullon"), srgb_to_linear(raw / 65535.0), rtol=2e-6, atol=1e-9)


def radiance_scene(h, w, rng):
    """Radiance over five decades (0.001 .. 100), per channel; pixel (0, 0) beyond every exposure."""
    L = np.exp(rng.uniform(np.log(1e-3), np.log(12.0), (h, w, 3)))
    L[0, 0] = 50.0  # saturated even in the shortest exposure (clips at 16)
    L[0, 1] = [0.4, 3.0, 12.0]  # saturated in the longest (1), the middle one (4), readable in the shortest only
    return L


def expose(L, factor, encoding, bits=8):
    """What a camera writes: the radiance of one exposure, clipped, encoded and quantised."""
    vmax = 2**bits - 1
    x = np.clip(L / factor, 0, 1)
    if encoding == "srgb":
        x = linear_to_srgb(x)
    return np.round(x * vmax).astype(np.uint8 if bits == 8 else np.uint16)


def quantisation_bound(raws, encoding, vmax=255):
    """Per pixel the largest radiance error that rounding one readable exposure can make: half a step
    of its value, through the decoding, times its factor (a merge of such readings is within the
    largest of them)."""
    dec = (lambda c: c) if encoding == "linear" else srgb_to_linear_vec
    bound = np.zeros(raws[0].shape)
    any_readable = np.zeros(raws[0].shape, bool)
    for raw, s in zip(raws, EXPOSURES):
        v = raw.astype(np.float64)
        step = np.maximum(dec(np.minimum(v + 0.5, vmax) / vmax) - dec(v / vmax), dec(v / vmax) - dec(np.maximum(v - 0.5, 0) / vmax))
        readable = (raw > 0) & (raw < vmax)
        bound = np.where(readable, np.maximum(bound, s * step), bound)
        any_readable |= readable
    # black in every exposure: the radiance is below half a step of the longest exposure
    return np.where(any_readable, bound, EXPOSURES[0] * dec(0.5 / vmax))


def srgb_to_linear_vec(c):
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@pytest.mark.parametrize("encoding", ["linear", "srgb"])
def test_exposures_merge_to_radiance_within_quantisation(tmp_path, rig, encoding):
    h, w = rig.camera.height, rig.camera.width
    cap = write_capture(tmp_path, rig, encoding, 8, exposures=EXPOSURES)
    L = radiance_scene(h, w, np.random.default_rng(5))
    raws = [expose(L, s, encoding) for s in EXPOSURES]
    for v in (0, 1):
        for (f, _), raw in zip(cap.exposures["fullon"], raws):
            write_image(cap.view_dir(v) / f"{f}.png", raw)
    c = load_capture(tmp_path)
    merged = c.photo(0, "fullon").astype(np.float64)
    ok = np.ones((h, w, 3), bool)
    ok[0, 0] = False
    err = np.abs(merged - L)
    bound = quantisation_bound(raws, encoding)
    assert np.all(err[ok] <= bound[ok] * (1 + 1e-4) + 1e-7), float(np.max((err - bound)[ok]))
    # pixel (0, 1): only the shortest exposure reads its blue channel; the others are saturated there
    assert abs(merged[0, 1, 2] - 12.0) <= 16 * 0.5 / 255 * 1.0001 + (0.05 if encoding == "srgb" else 0)
    # the point of merging: far better than the shortest exposure alone where the longest one reads the pixel
    alone = EXPOSURES[-1] * (raws[-1] / 255.0 if encoding == "linear" else srgb_to_linear_vec(raws[-1] / 255.0))
    dark = ok & (L < 0.5)
    assert np.median(np.abs(merged - L)[dark] / L[dark]) < np.median(np.abs(alone - L)[dark] / L[dark]) / 3

    # saturated in every exposure: the shortest exposure's clipping level, counted as saturated as a
    # single photo's clipped pixel is (features: ScreenedCapture; capture check: under the shortest exposure's file)
    np.testing.assert_array_equal(merged[0, 0], [16.0, 16.0, 16.0])
    screened = ScreenedCapture.of(c)
    screened.photo(0, "fullon")
    sat = screened.saturated[0]
    assert sat[0, 0] and int(sat.sum()) == 1  # pixel (0, 1) is saturated in two exposures only: readable
    rep = check_capture(tmp_path)
    assert rep.ok, rep.problems
    assert rep.saturated == {"views/00/fullon_e2.png": 1, "views/01/fullon_e2.png": 1}
    assert rep.photos_checked == 2 * len(EXPOSURES)


def test_exposures_round_trip_and_identity(tmp_path, rig):
    cap = write_capture(tmp_path, rig, "linear", 8, exposures=EXPOSURES)
    for v in (0, 1):
        for f, _ in cap.exposures["fullon"]:
            write_image(cap.view_dir(v) / f"{f}.png", np.full((rig.camera.height, rig.camera.width, 3), 100, np.uint8))
    c = load_capture(tmp_path)
    assert c.exposures == {"fullon": [("fullon_e0", 1.0), ("fullon_e1", 4.0), ("fullon_e2", 16.0)]}
    assert c.photo_scale == {"fullon": 16.0}
    assert c.to_dict()["photos"] == json.loads((tmp_path / "capture.json").read_text())["photos"]
    # a re-taken exposure changes the capture's identity (a rerun of its features is refused)
    before = capture_identity(c)
    assert before["photos"] == 2 * len(EXPOSURES)
    import os

    p = c.view_dir(1) / "fullon_e1.png"
    os.utime(p, ns=(p.stat().st_atime_ns, p.stat().st_mtime_ns + 10**9))
    assert capture_identity(c)["photos_sha256"] != before["photos_sha256"]


def test_missing_exposure_is_reported_by_name(tmp_path, rig):
    cap = write_capture(tmp_path, rig, "linear", 8, exposures=EXPOSURES)
    for v in (0, 1):
        for f, _ in cap.exposures["fullon"]:
            write_image(cap.view_dir(v) / f"{f}.png", np.full((rig.camera.height, rig.camera.width, 3), 255, np.uint8))
    (cap.view_dir(1) / "fullon_e1.png").unlink()
    (cap.view_dir(0) / "fullon.png").write_bytes(b"x")  # the merged photo's own name is no file of the capture
    rep = check_capture(tmp_path)
    assert f"{cap.view_dir(1) / 'fullon_e1.png'}: missing photo" in rep.problems
    assert any("fullon.png: extra file" in p for p in rep.problems)
    assert list(rep.saturated) == ["views/00/fullon_e2.png"]  # the incomplete view's photo is not counted
    assert read_image(cap.view_dir(0) / "fullon_e0.png").max() == 255


@pytest.mark.parametrize("edit,field", [
    (lambda p: p.update(scale=1.0), "photos.fullon"),
    (lambda p: p.update(exposures=[]), "photos.fullon.exposures"),
    (lambda p: p["exposures"][1].update(scale=0), "photos.fullon.exposures[1].scale"),
    (lambda p: p["exposures"][1].update(file="a/b"), "photos.fullon.exposures[1].file"),
    (lambda p: p["exposures"][1].update(file="fullon_e0"), "photos.fullon.exposures[1].file"),
    (lambda p: p["exposures"][0].update(gain=2), "photos.fullon.exposures[0]"),
])
def test_bad_exposures_name_the_field(tmp_path, rig, edit, field):
    write_capture(tmp_path, rig, "linear", 8, exposures=EXPOSURES)
    d = json.loads((tmp_path / "capture.json").read_text())
    edit(d["photos"]["fullon"])
    (tmp_path / "capture.json").write_text(json.dumps(d))
    with pytest.raises(FormatError) as e:
        load_capture(tmp_path)
    assert f"field '{field}'" in str(e.value) or field in str(e.value), str(e.value)


def test_exposure_file_clashing_with_another_photo_and_tiff_exposures(tmp_path, rig):
    write_capture(tmp_path, rig, "linear", 8, exposures=EXPOSURES)
    d = json.loads((tmp_path / "capture.json").read_text())
    d["photos"]["other"] = {"scale": 1.0}
    d["photos"]["fullon"]["exposures"][0]["file"] = "other"
    (tmp_path / "capture.json").write_text(json.dumps(d))
    with pytest.raises(FormatError, match="file 'other' belongs to photo 'fullon' too"):
        load_capture(tmp_path)
    d["photos"]["fullon"]["exposures"][0]["file"] = "fullon_e0"
    d["image"].update(file_type="tiff", bit_depth=32)
    (tmp_path / "capture.json").write_text(json.dumps(d))
    with pytest.raises(FormatError, match="exposures merge 8/16-bit PNG"):
        load_capture(tmp_path)
