"""``lumimvs features`` never reuses another capture's maps and never turns bad pixels into features."""

import json
import os
import shutil

import numpy as np
import pytest
import tifffile

from lumimvs.capture.format import load_capture
from lumimvs.capture.simulate import SimulateConfig
from lumimvs.capture.simulate import run as simulate
from lumimvs.cli import main
from lumimvs.errors import LumimvsError
from lumimvs.features.transform import FeatureConfig, run
from lumimvs.io.images import read_image, write_image

LITE = dict(rig="lightstage-lite", scale=0.03, views=3)


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    """Two small PNG captures of different scenes (as the CLI makes them) and a float TIFF one."""
    root = tmp_path_factory.mktemp("integrity")
    blob = simulate(SimulateConfig(scene="glossy-blob", patterns=("fullon", "faces"), **LITE), root / "cap0", progress=False)
    egg = simulate(SimulateConfig(scene="painted-egg", patterns=("fullon", "faces"), **LITE), root / "capEgg", progress=False)
    tif = simulate(SimulateConfig(scene="glossy-blob", patterns=("fullon",), file_type="tiff", **LITE), root / "tif",
                   progress=False)
    return blob, egg, tif


def _bytes(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_maps_of_another_capture_are_refused(captures, tmp_path, capsys):
    cap0, cap_egg, _ = captures
    out = tmp_path / "r0"
    assert main(["features", str(cap0), "--method", "fullon", "--out", str(out)]) == 0
    before = _bytes(out)
    capsys.readouterr()
    assert main(["features", str(cap_egg), "--method", "fullon", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "config.json: made from other inputs" in err and "capture.json" in err and "Traceback" not in err
    assert _bytes(out) == before                                   # nothing changed
    assert main(["features", str(cap0), "--method", "fullon", "--out", str(out)]) == 0   # its own capture: reused
    assert _bytes(out) == before
    assert main(["features", str(cap_egg), "--method", "fullon", "--out", str(out), "--overwrite"]) == 0
    doc = json.loads((out / "features" / "config.json").read_text())
    assert doc["made_from"]["capture"]["path"] == str(cap_egg)


def test_a_rewritten_photo_is_another_capture(captures, tmp_path):
    cap0 = captures[0]
    cap = tmp_path / "cap"
    shutil.copytree(cap0, cap)                                     # copy2 keeps the times: the same capture
    run(FeatureConfig(method="fullon"), cap, tmp_path / "rec", progress=False)
    moved = tmp_path / "moved"
    cap.rename(moved)                                              # moved: still the same capture
    run(FeatureConfig(method="fullon"), moved, tmp_path / "rec", progress=False)
    photo = moved / "views" / "01" / "fullon.png"
    st = photo.stat()
    os.utime(photo, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # re-taken
    with pytest.raises(LumimvsError, match=r"photo files \(sizes, modification times\)"):
        run(FeatureConfig(method="fullon"), moved, tmp_path / "rec", progress=False)


def test_a_record_without_identity_is_accepted_only_for_its_own_capture(captures, tmp_path):
    cap0, cap_egg, _ = captures
    run(FeatureConfig(method="fullon"), cap0, tmp_path / "rec", progress=False)
    record = tmp_path / "rec" / "features" / "config.json"
    doc = json.loads(record.read_text())
    del doc["made_from"]                                           # as an older lumimvs wrote it
    record.write_text(json.dumps(doc))
    run(FeatureConfig(method="fullon"), cap0, tmp_path / "rec", progress=False)
    with pytest.raises(LumimvsError, match="made from .*cap0, not .*capEgg"):
        run(FeatureConfig(method="fullon"), cap_egg, tmp_path / "rec", progress=False)


@pytest.mark.parametrize("value, what", [(np.nan, "NaN/inf"), (np.inf, "NaN/inf"), (-0.5, "negative")])
def test_non_finite_or_negative_tiff_pixels_are_refused(captures, tmp_path, capsys, value, what):
    cap = tmp_path / "cap"
    shutil.copytree(captures[2], cap)
    photo = cap / "views" / "02" / "fullon.tif"
    img = tifffile.imread(photo)
    img[10, 10] = value
    tifffile.imwrite(photo, img)
    assert main(["features", str(cap), "--method", "fullon", "--out", str(tmp_path / "rec")]) == 2
    err = capsys.readouterr().err
    assert str(photo) in err and what in err and "Traceback" not in err
    assert not (tmp_path / "rec").exists()                         # nothing written


def test_saturated_pixels_are_counted_and_masked_out_on_request(captures, tmp_path):
    cap = tmp_path / "cap"
    shutil.copytree(captures[0], cap)
    capture = load_capture(cap)
    mask = capture.mask(1)
    ys, xs = np.nonzero(mask)
    photo = capture.photo_path(1, "face_+z")
    raw = read_image(photo)
    raw[ys[:7], xs[:7], 1] = 65535                                 # 7 more object pixels clipped in one channel
    write_image(photo, raw)
    # independently: object pixels at 65535 in any channel of any face photo (the highlights clip some already)
    sat = [np.any([np.any(read_image(capture.photo_path(v, n)) == 65535, axis=-1)
                   for n in capture.pattern_set("faces").photos], axis=0) & capture.mask(v) for v in range(3)]
    want = [int(s.sum()) for s in sat]
    assert sat[1][ys[:7], xs[:7]].all()

    kept = run(FeatureConfig(method="albedo-normal"), cap, tmp_path / "kept", progress=False)
    doc = json.loads((kept / "config.json").read_text())
    assert doc["saturated_pixels"] == {"total": sum(want), "per_view": want, "masked_out": False}
    assert np.array_equal(read_image(tmp_path / "kept" / "masks" / "01.png") > 127, mask)

    fdir = run(FeatureConfig(method="albedo-normal", mask_saturated=True), cap, tmp_path / "rec", progress=False)
    doc = json.loads((fdir / "config.json").read_text())
    assert doc["saturated_pixels"] == {"total": sum(want), "per_view": want, "masked_out": True}
    for v in range(3):
        used = read_image(tmp_path / "rec" / "masks" / f"{v:02d}.png") > 127
        assert np.array_equal(used, capture.mask(v) & ~sat[v])
        assert np.all(np.load(fdir / f"{v:02d}.npy")[sat[v]] == 0)
    assert doc["pixels"] == sum(int(capture.mask(v).sum()) for v in range(3)) - sum(want)
    with pytest.raises(LumimvsError, match="other settings.*mask_saturated"):   # a setting of the maps
        run(FeatureConfig(method="albedo-normal"), cap, tmp_path / "rec", progress=False)


@pytest.mark.parametrize("option, value", [("--batch", "-5"), ("--batch", "0"), ("--pca", "0"), ("--pca", "nan")])
def test_bad_numbers_are_refused(captures, tmp_path, capsys, option, value):
    assert main(["features", str(captures[0]), "--method", "fullon", "--out", str(tmp_path / "rec"), option, value]) == 2
    err = capsys.readouterr().err
    assert option in err and "Traceback" not in err and not (tmp_path / "rec").exists()
    with pytest.raises(LumimvsError, match="FeatureConfig: field"):
        run(FeatureConfig(method="fullon", batch=0), captures[0], tmp_path / "rec", progress=False)
