"""The Mitsuba 3 bridge against our own renderer: camera, radiometry, the capture it writes, refusals."""

import json

import numpy as np
import pytest
from scipy.ndimage import binary_erosion

from lumimvs.capture import mitsuba_render as mr
from lumimvs.capture.scenes import load_scene
from lumimvs.capture.simulate import SimulateConfig, render_view
from lumimvs.cli import main
from lumimvs.errors import LumimvsError
from lumimvs.rig import AngularProfile, Camera, LedArray, Rig, load_rig

pytestmark = pytest.mark.skipif(not mr.mitsuba_available(), reason="import mitsuba fails (pip install 'lumimvs[mitsuba]')")


def small_rig(width: int = 96) -> Rig:
    """The paper rig with its camera at ``width`` pixels and square pixels (Mitsuba's sensor needs them)."""
    base = load_rig("lightstage-paper", 1.0)
    c = base.camera
    s = width / c.width
    K = c.K.copy()
    K[0, 0] *= s
    K[1, 1] *= s
    K[0, 2] = (K[0, 2] + 0.5) * s - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * s - 0.5
    cam = Camera(width, int(round(c.height * s)), K, c.cam_from_world)
    return Rig(base.leds, cam, base.turntable, base.working_volume, base.radiometric_scale, base.name)


LAMBERT = {"name": "lambert-sphere", "shape": {"type": "sphere", "radius": 40}, "size": 80, "center": [0, 0, 45],
           "material": {"type": "uniform", "rho_d": [0.8, 0.5, 0.3], "rho_s": 0.0, "alpha_x": 0.1}}


@pytest.mark.parametrize("stride", [1, 4])
def test_sensor_rays_are_the_rig_cameras(stride):
    """Mitsuba's ray through each pixel centre is ours: the same pixel within 0.01 px."""
    mi = mr.import_mitsuba()
    rig = load_rig("lightstage-paper", 0.125)
    sensor = mi.load_dict(mr.sensor_dict(rig, spp=1, stride=stride))
    W, H = sensor.film().size()
    rng = np.random.default_rng(0)
    ij = np.stack([rng.integers(0, W, 50), rng.integers(0, H, 50)], 1)
    ij[:4] = [[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1]]
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(*((ij + 0.5) / [W, H]).T.astype(np.float32)), mi.Point2f(0.5, 0.5))
    d = np.array(ray.d).reshape(3, -1).T
    o = np.array(ray.o).reshape(3, -1).T
    uv, _ = rig.camera.project(o + 500 * d)  # a point far along Mitsuba's ray, projected by our camera
    assert np.abs(uv - ij * stride).max() < 0.01


def _three_patterns(rig):
    """Full-on, the camera wall, and a pattern lit on one corner of every face (a flipped LED texture fails it)."""
    n = rig.leds.layout.leds_per_side
    r, c = np.divmod(np.arange(rig.n_leds) % (n * n), n)
    corner = ((r < n // 3) & (c < n // 2)).astype(float)
    face = rig.leds.layout.face_index()
    return np.stack([np.ones(rig.n_leds), (face == 1).astype(float), corner], 1).astype(np.float32)


def _interior_ratios(desc):
    """Mitsuba's photos over ours of scene ``desc`` in the three patterns, over the lit interior:
    per pattern, the ratio of the means and the median ratio per pixel, per channel."""
    rig = small_rig(96)
    scene = load_scene(desc, rig.working_volume)
    W = _three_patterns(rig)
    cfg = SimulateConfig(shadows=False, supersample=1, spp=256, max_depth=2)
    ours = render_view(scene, rig, 0.3, W, cfg)
    theirs = mr.render_view(scene, rig, 0.3, W, cfg)
    assert theirs.photos.shape == ours.photos.shape
    assert np.array_equal(theirs.mask, ours.mask) and np.array_equal(theirs.depth, ours.depth)
    inner = binary_erosion(ours.mask, iterations=2)
    out = []
    for k in range(W.shape[1]):
        a, b = theirs.photos[..., k][inner], ours.photos[..., k][inner]
        lit = b.mean(1) > 0.05 * b.mean(1).max()
        assert lit.sum() > 150
        out.append((a[lit].mean(0) / b[lit].mean(0), np.median(a[lit] / b[lit], axis=0)))
    # the directly seen LEDs are hidden: away from the object the photos are black
    assert theirs.photos[binary_erosion(~ours.mask, iterations=2)].max() == 0
    return out


def test_lambertian_sphere_radiometry_matches_ours():
    """Our renderer and Mitsuba agree within 1 % on a Lambertian sphere away from its edges: the
    means (no bias) and the per-pixel medians (noise only)."""
    for k, (ratio, med) in enumerate(_interior_ratios(LAMBERT)):
        assert np.all(np.abs(ratio - 1) < 0.01), (k, ratio)
        assert np.all(np.abs(med - 1) < 0.01), (k, med)


@pytest.mark.slow
def test_coated_sphere_is_mitsubas_rough_plastic():
    """A plastic sphere (``coat_ior``, mapped to ``roughplastic``), its diffuse light through the
    coat only (``rho_s = 0``): within 3 % of ours, and the same ratio under every pattern within
    1 %, so the coat's angular shape agrees (Mitsuba's coarser internal reflectance scales its
    diffuse lobe by 1-2 %, ``tests/render/test_coat.py``)."""
    plastic = {**LAMBERT, "name": "plastic-sphere", "material": {**LAMBERT["material"], "alpha_x": 0.15, "coat_ior": 1.5}}
    got = _interior_ratios(plastic)
    full_on = got[0][0]
    for k, (ratio, med) in enumerate(got):
        assert np.all(np.abs(ratio - 1) < 0.03), (k, ratio)
        assert np.all(np.abs(ratio / full_on - 1) < 0.01), (k, ratio / full_on)
        assert np.all(np.abs(med - 1) < 0.03), (k, med)


def test_glossy_mapping_sets_reflectances_above_one():
    """rho_s = 2 is a scale factor: the mixed conductor's reflectance is set to 2 rho_s after construction."""
    rig = small_rig(32)
    scene = load_scene("glossy-blob", rig.working_volume)
    stage = mr.MitsubaLightstage(scene, rig)
    spec = np.array(stage.params["object.bsdf.bsdf_1.specular_reflectance.value"]).ravel()
    assert np.allclose(spec, 4.0)
    diff = np.array(stage.params["object.bsdf.bsdf_0.reflectance.value"]).ravel()
    assert np.allclose(diff, [0.5, 0.44, 0.4])


def test_refuses_what_it_cannot_render():
    rig = small_rig(32)
    aniso = load_scene("brushed-torus", rig.working_volume)
    with pytest.raises(LumimvsError, match="anisotropic"):
        mr.MitsubaLightstage(aniso, rig)
    with pytest.raises(LumimvsError, match="procedural"):
        mr.bsdf_for_material({"type": "procedural"})
    with pytest.raises(LumimvsError, match="square pixels"):
        mr.check_rig(load_rig("lightstage-paper", 1 / 32))
    leds = LedArray(rig.leds.positions, rig.leds.normals, rig.leds.intensities, AngularProfile("cosine_power", 3.0),
                    rig.leds.layout)
    with pytest.raises(LumimvsError, match="profile"):
        mr.check_rig(Rig(leds, rig.camera, rig.turntable, rig.working_volume))
    cam = Camera(rig.camera.width, rig.camera.height, rig.camera.K, rig.camera.cam_from_world, [0.1, 0, 0, 0, 0])
    with pytest.raises(LumimvsError, match="camera.dist"):
        mr.check_rig(Rig(rig.leds, cam, rig.turntable, rig.working_volume))


def test_cli_capture_loads_and_passes_check(tmp_path, capsys):
    """``lumimvs simulate --renderer mitsuba`` writes a capture that loads and passes ``capture check``."""
    from lumimvs.capture.format import load_capture

    rig_path = tmp_path / "rig.json"
    rig_path.write_text(json.dumps(small_rig(64).to_dict()))
    out = tmp_path / "cap"
    args = ["simulate", "--renderer", "mitsuba", "--rig", str(rig_path), "--scale", "1", "--views", "2", "--spp", "4",
            "--patterns", "fullon,faces", "--scene", "glossy-blob", "--out", str(out)]
    assert main(args) == 0
    assert main(["capture", "check", str(out)]) == 0
    cap = load_capture(out)
    assert cap.extra["simulation"]["config"]["renderer"] == "mitsuba"
    full = cap.photo(1, "fullon")
    mask = np.load(out / "gt/views/01/mask.npy")
    assert mask.any() and (out / "gt/samples.ply").is_file()
    assert full[mask].mean() > 0
    assert main(args) == 0  # resumes: nothing to redo
    assert main(args[:-2] + ["--spp", "8", "--out", str(out)]) == 2  # other settings are refused
    assert "spp" in capsys.readouterr().err


def test_cli_refuses_non_square_pixels(tmp_path, capsys):
    out = tmp_path / "cap"
    assert main(["simulate", "--renderer", "mitsuba", "--scale", "0.03125", "--views", "2", "--patterns", "fullon",
                 "--out", str(out)]) == 2
    assert "square pixels" in capsys.readouterr().err


def test_object_window_is_the_mask_box_with_a_margin():
    mask = np.zeros((20, 30), bool)
    mask[5:8, 10:20] = True
    assert mr.object_window(mask, margin=3) == (7, 2, 16, 9)
    assert mr.object_window(np.ones((4, 5), bool)) == (0, 0, 5, 4)
    assert mr.object_window(np.zeros((4, 5), bool)) is None
