import json
import shutil

import numpy as np
import pytest

from lumimvs.capture.format import check_capture, load_capture
from lumimvs.capture.simulate import SimulateConfig, run
from lumimvs.cli import main
from lumimvs.errors import FormatError
from lumimvs.io.images import read_image, write_image


@pytest.fixture
def cap(small_capture, tmp_path):
    dst = tmp_path / "cap"
    shutil.copytree(small_capture, dst)
    return dst


def _edit_json(root, fn):
    p = root / "capture.json"
    d = json.loads(p.read_text())
    fn(d)
    p.write_text(json.dumps(d))


def test_clean_capture_checks_ok(cap, capsys):
    rep = check_capture(cap)
    assert rep.ok and rep.photos_checked == 4 * 7
    assert main(["capture", "check", str(cap)]) == 0
    c = load_capture(cap)
    assert c.photos(0, "faces").shape == (6, 94, 128, 3)
    assert c.mask(0).any()


@pytest.mark.parametrize("fault,expect", [
    ("missing", "missing photo"),
    ("extra", "extra file"),
    ("size", "size 10x12"),
    ("channels", "1 channel"),
    ("nan", "NaN"),
    ("negative", "negative"),
    ("empty_mask", "empty mask"),
])
def test_file_faults_are_all_reported(cap, fault, expect, capsys):
    v0 = cap / "views" / "00"
    if fault == "missing":
        (v0 / "fullon.tif").unlink()
    elif fault == "extra":
        (v0 / "holiday.jpg").write_bytes(b"x")
    elif fault == "size":
        write_image(v0 / "fullon.tif", np.zeros((12, 10, 3), np.float32))
    elif fault == "channels":
        write_image(v0 / "fullon.tif", np.zeros((94, 128), np.float32))
    elif fault in ("nan", "negative"):
        img = read_image(v0 / "face_+x.tif").copy()
        img[3, 4, 0] = np.nan if fault == "nan" else -1.0
        write_image(v0 / "face_+x.tif", img)
    elif fault == "empty_mask":
        write_image(v0 / "mask.png", np.zeros((94, 128), np.uint8))
    rep = check_capture(cap)
    assert not rep.ok
    assert any(expect in p for p in rep.problems), rep.problems
    assert all(str(cap) in p for p in rep.problems)  # every problem names its file
    capsys.readouterr()
    assert main(["capture", "check", str(cap)]) == 2
    assert expect in capsys.readouterr().out


def test_bit_depth_fault(tmp_path):
    out = tmp_path / "png"
    run(SimulateConfig(scene="glossy-blob", rig="lightstage-lite", scale=1 / 32, views=2, supersample=1, shadows=False,
                       patterns=("fullon",), bit_depth=16), out, progress=False)
    assert check_capture(out).ok
    write_image(out / "views/01/fullon.png", np.zeros((94, 128, 3), np.uint8))
    rep = check_capture(out)
    assert any("uint8" in p and "16-bit" in p for p in rep.problems)


@pytest.mark.parametrize("edit,field", [
    (lambda d: d["pattern_sets"][1]["photos"].pop(), "pattern_sets[1].photos"),
    (lambda d: d["views"][1].__setitem__("theta", 0.3), "views[1].theta"),
    (lambda d: d["image"].__setitem__("width", 100), "image"),
    (lambda d: d["image"].__setitem__("bit_depth", 12), "image.bit_depth"),
    (lambda d: d["photos"]["fullon"].__setitem__("scale", -1), "photos.fullon.scale"),
    (lambda d: d.pop("views"), "views"),
])
def test_capture_json_faults_name_the_field(cap, edit, field):
    _edit_json(cap, edit)
    with pytest.raises(FormatError) as e:
        load_capture(cap)
    assert e.value.field == field and "capture.json" in str(e.value)


def test_linear_set_pattern_count_mismatch(tmp_path, rng):
    W = rng.normal(size=(3, 1536))
    np.save(tmp_path / "W.npy", W)
    out = tmp_path / "lin"
    run(SimulateConfig(scene="glossy-blob", rig="lightstage-lite", scale=1 / 32, views=2, supersample=1, shadows=False,
                       patterns=("matrix",), pattern_file=str(tmp_path / "W.npy"), noise=False, file_type="tiff"),
        out, progress=False)
    assert load_capture(out).pattern_set("matrix").n_patterns == 3
    _edit_json(out, lambda d: d["pattern_sets"][0]["scale_pos"].pop())
    with pytest.raises(FormatError, match="pattern count mismatch"):
        load_capture(out)


def test_saturation_is_counted(tmp_path):
    out = tmp_path / "sat"
    run(SimulateConfig(scene="glossy-blob", rig="lightstage-lite", scale=1 / 32, views=2, supersample=1, shadows=False,
                       patterns=("fullon",), bit_depth=8, exposure_headroom=0.5), out, progress=False)
    rep = check_capture(out)
    assert rep.ok and sum(rep.saturated.values()) > 0


def test_16bit_rgb_capture_loads_bit_exact(tmp_path):
    out = tmp_path / "c16"
    run(SimulateConfig(scene="painted-egg", rig="lightstage-lite", scale=1 / 32, views=2, supersample=1, shadows=False,
                       patterns=("fullon",), bit_depth=16), out, progress=False)
    cap = load_capture(out)
    raw = read_image(out / "views/00/fullon.png")
    assert raw.dtype == np.uint16 and raw.shape == (94, 128, 3) and len(np.unique(raw)) > 1000
    np.testing.assert_array_equal(cap.photo(0, "fullon"), raw.astype(np.float32) / np.float32(65535) * np.float32(cap.photo_scale["fullon"]))


# ------------------------------------------------------------ strictness (issue 17)
def _linear_capture(tmp_path):
    out = tmp_path / "lin"
    run(SimulateConfig(scene="glossy-blob", rig="lightstage-lite", scale=1 / 32, views=2, supersample=1, shadows=False,
                       noise=False, patterns=("matrix", "fullon"), pattern_file=str(_pattern_file(tmp_path)),
                       file_type="tiff"), out, progress=False)
    return out


def _pattern_file(tmp_path):
    W = np.random.default_rng(0).normal(size=(3, 1536))
    path = tmp_path / "W.npy"
    np.save(path, W)
    return path


@pytest.mark.parametrize("edit,match", [
    (lambda d: d.__setitem__("pattern_set", d.pop("pattern_sets")), r"field 'pattern_set'.*did you mean 'pattern_sets'"),
    (lambda d: d["image"].__setitem__("bitdepth", d["image"].pop("bit_depth")), r"image\.bitdepth.*did you mean 'bit_depth'"),
    (lambda d: d["views"][0].__setitem__("thetta", 0.0), r"views\[0\]\.thetta.*did you mean 'theta'"),
    (lambda d: d["photos"]["fullon"].__setitem__("scael", 1.0), r"photos\.fullon\.scael.*did you mean 'scale'"),
    (lambda d: d["pattern_sets"][0].__setitem__("phtos", []), r"pattern_sets\[0\]\.phtos.*did you mean 'photos'"),
    (lambda d: d["views"][1].__setitem__("theta", float("nan")), r"views\[1\]\.theta.*finite"),
    (lambda d: d["views"].append(dict(d["views"][0])), r"views\[4\]\.index.*listed twice"),
    (lambda d: d["views"].__setitem__(1, {**d["views"][1], "dir": d["views"][0]["dir"]}), r"views\[1\]\.dir.*listed twice"),
    (lambda d: d["views"][0].__setitem__("dir", "../../elsewhere"), r"views\[0\]\.dir.*inside the capture"),
    (lambda d: [s["photos"].append("face_+x") for s in d["pattern_sets"] if s["kind"] == "fullon"],
     r"a fullon set has 1 photo"),
    (lambda d: d["views"][0].__setitem__("index", True), r"views\[0\]\.index"),
])
def test_capture_json_strictness(cap, edit, match):
    _edit_json(cap, edit)
    with pytest.raises(FormatError, match=match):
        load_capture(cap)


@pytest.mark.parametrize("key,value,match", [("scale_neg", -1.0, "negative factor"), ("scale_pos", float("nan"), "finite"),
                                             ("scale_pos", "abc", "finite")])
def test_linear_set_factors_are_checked(tmp_path, key, value, match, capsys):
    out = _linear_capture(tmp_path)
    assert check_capture(out).ok

    def edit(d):
        s = next(s for s in d["pattern_sets"] if s["kind"] == "linear")
        s[key][1] = value
    _edit_json(out, edit)
    with pytest.raises(FormatError, match=rf"pattern_sets\[0\]\.{key}.*{match}"):
        load_capture(out)
    capsys.readouterr()
    assert main(["capture", "check", str(out)]) == 2  # capture check used to report nothing
    assert key in capsys.readouterr().err


def test_capture_check_prints_the_rigs_warnings(cap, capsys):
    d = json.loads((cap / "rig.json").read_text())
    n = len(load_capture(cap).rig.leds)
    d["leds"].pop("intensity")
    d["leds"]["intensities"] = [1.0] * (n - 2) + [0.0, 0.0]
    (cap / "rig.json").write_text(json.dumps(d))
    assert check_capture(cap).warnings and check_capture(cap).ok
    capsys.readouterr()
    assert main(["capture", "check", str(cap)]) == 0
    assert "warning:" in capsys.readouterr().out


def test_capture_check_names_view_folders_capture_json_does_not_list(cap, capsys):
    c = load_capture(cap)
    stray = c.view_dir(0).parent / "99"
    shutil.copytree(c.view_dir(0), stray)
    rep = check_capture(cap)
    assert rep.ok and any(str(stray) in w for w in rep.warnings), rep.warnings
    assert main(["capture", "check", str(cap)]) == 0
    assert "does not list" in capsys.readouterr().out
