import copy
import json

import numpy as np
import pytest
from helpers import random_points

from lumimvs.errors import RigError
from lumimvs.render import render_lumitexels
from lumimvs.rig import AngularProfile, Camera, LedArray, Rig, Turntable, get_preset, load_rig


def test_paper_preset_geometry():
    rig = get_preset("lightstage-paper")
    assert rig.n_leds == 24576
    p, n = rig.leds.positions, rig.leds.normals
    # every LED sits on one of the six faces and emits into the box
    on_face = np.isclose(np.abs(p[:, 0]), 368) | np.isclose(np.abs(p[:, 1]), 368) | np.isclose(np.abs(p[:, 2]), 357)
    assert on_face.all()
    assert np.all(np.sum(p * n, axis=1) < 0)
    for axis, h in ((0, 368), (1, 368), (2, 357)):
        assert np.sum(np.isclose(p[:, axis], h) & np.isclose(n[:, axis], -1)) == 4096
    # 10 mm pitch within a face
    face = p[np.isclose(p[:, 2], 357)]
    assert sorted(set(np.round(face[:, 0], 6)))[:2] == [-315.0, -305.0]
    np.testing.assert_allclose(rig.camera.center, [-395, 14, 325], atol=1e-9)
    assert (rig.camera.width, rig.camera.height) == (4096, 3000)
    assert rig.turntable.num_views == 24


def test_camera_frames_working_volume_tightly():
    rig = get_preset("lightstage-paper")
    lo, hi = rig.working_volume
    phi = np.linspace(0, 2 * np.pi, 360)
    rim = np.concatenate([np.stack([75 * np.cos(phi), 75 * np.sin(phi), np.full_like(phi, z)], -1) for z in (lo[2], hi[2])])
    uv, depth = rig.camera.project(rim)
    assert np.all(depth > 0)
    assert uv[:, 0].min() >= 0 and uv[:, 0].max() <= 4095 and uv[:, 1].min() >= 0 and uv[:, 1].max() <= 2999
    span = uv.max(0) - uv.min(0)
    assert span.max() / np.array([4096, 3000])[np.argmax(span / [4096, 3000])] > 0.9  # tight along one axis
    # the working-volume centre on the axis projects to the image centre
    uv_c, _ = rig.camera.project(np.array([0.0, 0, 45]))
    np.testing.assert_allclose(uv_c, [2047.5, 1499.5], atol=1e-6)


def test_scaled_camera():
    small = get_preset("lightstage-paper", scale=0.125).camera
    big = get_preset("lightstage-paper").camera
    assert (small.width, small.height) == (512, 375)
    x = np.array([[10.0, -20, 50], [60, 40, -10]])
    uv_b, _ = big.project(x)
    uv_s, _ = small.project(x)
    # pixel-centre convention: (u + 0.5) scales with the image
    np.testing.assert_allclose(uv_s + 0.5, (uv_b + 0.5) * np.array([512 / 4096, 375 / 3000]), atol=1e-9)


def test_lite_preset():
    rig = get_preset("lightstage-lite")
    assert rig.n_leds == 6 * 16 * 16
    np.testing.assert_allclose(rig.camera.center, get_preset("lightstage-paper").camera.center)


def test_unit_fullon_normalisation():
    # a white Lambertian point at the origin facing up measures 1 under all LEDs on
    for name in ("lightstage-paper", "lightstage-lite"):
        rig = get_preset(name)
        from lumimvs.render import SurfacePoints

        pt = SurfacePoints(np.zeros((1, 3)), np.array([[0.0, 0, 1]]), np.array([[1.0, 0, 0]]),
                           np.ones(1), np.zeros(1), np.full(1, 0.1), np.full(1, 0.1))
        total = render_lumitexels(pt, rig, 0.0, backend="reference").sum()
        assert total == pytest.approx(1.0, rel=1e-9)


def _custom_rig():
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(40, 3)) * 100
    nrm = -pos / np.linalg.norm(pos, axis=1, keepdims=True)
    leds = LedArray(pos, nrm, rng.uniform(1, 3, 40), AngularProfile("table", angles_deg=(0, 45, 90), values=(1, 0.7, 0)))
    cam = Camera(640, 480, np.array([[600.0, 0.5, 320], [0, 610, 240], [0, 0, 1]]),
                 Camera.look_at((-400, 10, 300), (0, 0, 40)), np.array([0.05, -0.01, 0.001, -0.002, 0.003]))
    return Rig(leds, cam, Turntable(np.sort(rng.uniform(0, 6, 7))), radiometric_scale=2.5, name="custom-test")


@pytest.mark.parametrize("make", [lambda: get_preset("lightstage-paper", scale=0.125), lambda: get_preset("lightstage-lite"),
                                  _custom_rig])
def test_rig_json_round_trip(make, tmp_path, rng):
    rig = make()
    path = rig.save(tmp_path / "rig.json")
    back = Rig.load(path)
    assert back.to_dict() == rig.to_dict()
    assert back.fingerprint() == rig.fingerprint()
    np.testing.assert_array_equal(back.leds.positions, rig.leds.positions)
    pts = random_points(rng, 4)
    np.testing.assert_array_equal(render_lumitexels(pts, back, 0.4), render_lumitexels(pts, rig, 0.4))
    assert load_rig(path).fingerprint() == rig.fingerprint()


def test_preset_rig_json_is_compact(tmp_path):
    path = get_preset("lightstage-paper").save(tmp_path / "rig.json")
    assert path.stat().st_size < 4000  # the box is described by its parameters, not 24,576 positions
    assert "box" in json.loads(path.read_text())["leds"]


def test_leds_from_npz(tmp_path):
    rig = _custom_rig()
    np.savez(tmp_path / "leds.npz", positions=rig.leds.positions, normals=rig.leds.normals,
             intensities=rig.leds.intensities)
    d = rig.to_dict()
    for k in ("positions", "normals", "intensities"):
        d["leds"].pop(k)
    d["leds"]["file"] = "leds.npz"
    (tmp_path / "rig.json").write_text(json.dumps(d))
    back = Rig.load(tmp_path / "rig.json")
    assert back.fingerprint() == rig.fingerprint()


def _mutations():
    """(description, mutate(dict), field the error must name)."""
    def drop(*keys):
        def f(d):
            x = d
            for k in keys[:-1]:
                x = x[k]
            del x[keys[-1]]
        return f

    def setv(value, *keys):
        def f(d):
            x = d
            for k in keys[:-1]:
                x = x[k]
            x[keys[-1]] = value
        return f

    return [
        ("missing camera", drop("camera"), "camera"),
        ("missing K", drop("camera", "K"), "camera.K"),
        ("missing turntable", drop("turntable"), "turntable"),
        ("K wrong shape", setv([[1, 0, 0], [0, 1, 0]], "camera", "K"), "camera.K"),
        ("NaN translation", setv([0, float("nan"), 1], "camera", "cam_from_world", "t"), "camera.cam_from_world.t"),
        ("not a rotation", setv([[1, 0, 0], [0, 2, 0], [0, 0, 1]], "camera", "cam_from_world", "R"), "camera.cam_from_world.R"),
        ("non-unit normal", lambda d: d["leds"]["normals"].__setitem__(3, [0.0, 0.0, 2.0]), "leds.normals"),
        ("negative intensity", lambda d: d["leds"]["intensities"].__setitem__(5, -1.0), "leds.intensities"),
        ("NaN position", lambda d: d["leds"]["positions"].__setitem__(0, [float("nan"), 0, 0]), "leds.positions"),
        ("positions wrong shape", setv([[1.0, 2.0]], "leds", "positions"), "leds.positions"),
        ("bad profile", setv({"type": "gaussian"}, "leds", "profile"), "leds.profile.type"),
        ("bad width", setv(-5, "camera", "width"), "camera.width"),
        ("bad scale", setv(0, "radiometric_scale"), "radiometric_scale"),
        ("wrong format", setv("colmap", "format"), "format"),
        ("empty angles", setv([], "turntable", "angles"), "turntable.angles"),
    ]


@pytest.mark.parametrize("desc,mutate,field", _mutations(), ids=[m[0] for m in _mutations()])
def test_malformed_rig_json_names_the_field(desc, mutate, field, tmp_path):
    d = copy.deepcopy(_custom_rig().to_dict())
    mutate(d)
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(d))
    with pytest.raises(RigError) as e:
        Rig.load(path)
    assert e.value.field == field
    assert str(path) in str(e.value) and f"'{field}'" in str(e.value)


def test_malformed_box(tmp_path):
    d = get_preset("lightstage-lite").to_dict()
    d["leds"]["box"]["leds_per_side"] = 0
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(d))
    with pytest.raises(RigError, match="leds.box.leds_per_side"):
        Rig.load(path)
    d["leds"]["box"].update(leds_per_side=64, pitch=20.0)  # 1.26 m of LEDs in a 0.74 m box
    path.write_text(json.dumps(d))
    with pytest.raises(RigError, match="do not fit"):
        Rig.load(path)


def test_not_json_and_missing_file(tmp_path):
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(RigError, match="not valid JSON"):
        Rig.load(tmp_path / "bad.json")
    with pytest.raises(RigError, match="no such file"):
        load_rig(tmp_path / "nope.json")
    with pytest.raises(RigError, match="unknown rig preset|not a preset"):
        load_rig("lightstage-huge")


def test_fingerprint_changes_with_geometry():
    a = get_preset("lightstage-lite")
    b = get_preset("lightstage-lite")
    assert a.fingerprint() == b.fingerprint()
    b.leds.intensities[0] *= 1.01
    assert a.fingerprint() != b.fingerprint()
    assert a.fingerprint() != get_preset("lightstage-paper").fingerprint()
    # resolution and view count do not change what a model learned
    assert get_preset("lightstage-lite", scale=0.125, num_views=12).fingerprint() == a.fingerprint()
