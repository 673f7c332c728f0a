"""rig.json strictness: unknown keys, encodings, and the physical sanity checks of ``Rig.check``."""

import json
import warnings

import numpy as np
import pytest

from lumimvs.errors import RigError
from lumimvs.rig import Rig, Turntable, get_preset, load_rig
from lumimvs.rig.validate import RigWarning


def _doc(**changes):
    d = get_preset("lightstage-lite", scale=1 / 32).to_dict()
    return d


def _write(tmp_path, d):
    p = tmp_path / "rig.json"
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize("where,bad,good", [
    ((), "radiometric_scal", "radiometric_scale"),
    ((), "workingvolume", "working_volume"),
    (("leds",), "intensty", "intensity"),
    (("leds", "box"), "pitsch", "pitch"),
    (("camera",), "distortion", "dist"),
    (("camera", "cam_from_world"), "T", "t"),
    (("turntable",), "num_view", "num_views"),
    (("working_volume",), "maxx", "max"),
    (("leds", "profile"), "exponent", None),  # a cosine profile has no exponent: it would be ignored
])
def test_unknown_key_is_an_error_with_a_suggestion(tmp_path, where, bad, good):
    d = _doc()
    x = d
    for k in where:
        x = x[k]
    x[bad] = x.pop(good) if good in x else 2.0
    with pytest.raises(RigError) as e:
        Rig.load(_write(tmp_path, d))
    msg = str(e.value)
    assert "rig.json" in msg and bad in msg and "unknown key" in msg
    if good is not None and good != "dist":
        assert f"did you mean {good!r}" in msg


def test_non_utf8_rig_json(tmp_path):
    p = tmp_path / "rig.json"
    p.write_bytes(json.dumps(_doc()).encode("utf-16"))
    with pytest.raises(RigError, match=r"rig\.json.*not UTF-8"):
        Rig.load(p)


def test_led_normals_facing_out_of_the_box(tmp_path):
    d = _doc()
    rig = get_preset("lightstage-lite", scale=1 / 32)
    d["leds"] = {"positions": rig.leds.positions.tolist(), "normals": (-rig.leds.normals).tolist(),
                 "intensity": 1.0}
    with pytest.raises(RigError, match=r"leds\.normals.*emit away from the working volume"):
        Rig.load(_write(tmp_path, d))


@pytest.mark.parametrize("value,match", [(0.0, "every LED has intensity 0"), (1e35, "absurd intensity"),
                                         (-1.0, "must be >= 0"), (float("inf"), "finite")])
def test_absurd_intensities(tmp_path, value, match):
    d = _doc()
    d["leds"]["intensity"] = value
    text = json.dumps(d).replace("Infinity", "1e999")  # JSON reads 1e999 as inf
    p = tmp_path / "rig.json"
    p.write_text(text)
    with pytest.raises(RigError, match=match):
        Rig.load(p)


def test_dead_leds_are_a_warning_that_capture_check_would_print(tmp_path):
    d = _doc()
    n = len(get_preset("lightstage-lite").leds)
    d["leds"].pop("intensity")
    d["leds"]["intensities"] = [1.0] * (n - 3) + [0.0] * 3
    with pytest.warns(RigWarning, match="3 LED.*intensity 0"):
        rig = Rig.load(_write(tmp_path, d))
    assert any("intensity 0" in w for w in rig.check())


def test_camera_that_does_not_see_the_working_volume(tmp_path):
    d = _doc()
    R = np.asarray(d["camera"]["cam_from_world"]["R"])
    d["camera"]["cam_from_world"]["R"] = (np.diag([-1.0, 1, -1]) @ R).tolist()  # turned around
    d["camera"]["cam_from_world"]["t"] = (np.diag([-1.0, 1, -1]) @ d["camera"]["cam_from_world"]["t"]).tolist()
    with pytest.raises(RigError, match=r"field 'camera'.*does not see the working volume"):
        Rig.load(_write(tmp_path, d))


def test_camera_that_cuts_off_part_of_the_volume_warns(tmp_path):
    d = _doc()
    d["camera"]["K"][0][0] *= 3  # zoomed in: the rim of the swept volume leaves the image
    d["camera"]["K"][1][1] *= 3
    with pytest.warns(RigWarning, match="outside the image"):
        Rig.load(_write(tmp_path, d))


def test_presets_have_no_warnings(tmp_path):
    for name in ("lightstage-paper", "lightstage-lite"):
        path = get_preset(name, scale=0.125).save(tmp_path / f"{name}.json")
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            Rig.load(path)


@pytest.mark.parametrize("angles,match", [([0.0, 1.0, 1.0], "views 1 and 2 have the same angle"),
                                          ([0.0, 2 * np.pi, 3.0], "views 0 and 1 have the same angle"),
                                          ([0.0, 1e999, 3.0], "NaN or inf")])
def test_turntable_angles(tmp_path, angles, match):
    d = _doc()
    d["turntable"] = {"angles": angles}
    p = tmp_path / "rig.json"
    p.write_text(json.dumps(d).replace("Infinity", "1e999"))
    with pytest.raises(RigError, match=match):
        Rig.load(p)


@pytest.mark.parametrize("n", [0, 10**9, True])
def test_absurd_view_counts(tmp_path, n):
    d = _doc()
    d["turntable"] = {"num_views": n}
    with pytest.raises(RigError, match="turntable.num_views"):
        Rig.load(_write(tmp_path, d))
    if n is not True:
        with pytest.raises(RigError, match="--views"):
            Turntable.uniform(n)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf"), 1e-9, 1e6])
def test_bad_scale_is_refused_not_ignored(tmp_path, scale):
    # load_rig(spec, 0) used to give the full-size preset (``scale or 1.0``); NaN a ValueError
    with pytest.raises(RigError, match="--scale"):
        load_rig("lightstage-lite", scale)
    path = get_preset("lightstage-lite").save(tmp_path / "rig.json")
    with pytest.raises(RigError, match="--scale"):
        load_rig(path, scale)


def test_huge_numbers_are_errors_not_overflows(tmp_path):
    d = _doc()
    d["radiometric_scale"] = 10**400
    with pytest.raises(RigError, match="radiometric_scale"):
        Rig.load(_write(tmp_path, d))
    d = _doc()
    d["camera"]["K"][0][0] = 10**400
    with pytest.raises(RigError, match=r"camera\.K"):
        Rig.load(_write(tmp_path, d))
    d = _doc()
    d["leds"]["box"]["leds_per_side"] = 10**6  # 6e12 LEDs
    with pytest.raises(RigError, match="leds_per_side.*absurd"):
        Rig.load(_write(tmp_path, d))
