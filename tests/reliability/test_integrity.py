"""Defects found by reading (issue 17): a stale renderer cache, DiLiGenT-MV views of one pose."""

import numpy as np
import pytest
import scipy.io

from lumimvs.cli import main
from lumimvs.errors import FormatError
from lumimvs.render.lumitexel import render_lumitexels
from lumimvs.render.points import SurfacePoints
from lumimvs.rig import get_preset


def _points(P=16):
    rng = np.random.default_rng(1)
    n = np.tile([0.0, 0, 1], (P, 1))
    t = np.tile([1.0, 0, 0], (P, 1))
    return SurfacePoints(rng.uniform(-30, 30, (P, 3)), n, t, np.full(P, 0.5), np.full(P, 0.3), np.full(P, 0.2),
                         np.full(P, 0.2))


def test_renderer_sees_an_in_place_edit_of_the_leds():
    """The float32 LED arrays were cached by ``id(rig.leds)``: scaling the intensities in place
    (a recalibration) kept rendering with the old ones."""
    rig = get_preset("lightstage-lite")
    pts = _points()
    before = render_lumitexels(pts, rig, 0.3)
    rig.leds.intensities *= 2.0
    after = render_lumitexels(pts, rig, 0.3)
    np.testing.assert_allclose(after, 2 * before, rtol=1e-6)
    rig.leds.normals[:] = rig.leds.normals  # unchanged content: still a hit, same numbers
    np.testing.assert_array_equal(render_lumitexels(pts, rig, 0.3), after)
    rig.leds.positions[0] += 1.0
    fresh = get_preset("lightstage-lite")
    fresh.leds.positions[0] += 1.0
    fresh.leds.intensities *= 2.0
    np.testing.assert_array_equal(render_lumitexels(pts, rig, 0.3), render_lumitexels(pts, fresh, 0.3))


@pytest.fixture(scope="module")
def tiny_diligent(tmp_path_factory):
    root = tmp_path_factory.mktemp("dil")
    assert main(["diligent", "synth", "--out", str(root), "--object", "egg", "--scene", "painted-egg",
                 "--size", "32", "27", "--views", "3", "--no-noise", "--quiet"]) == 0
    return root


def test_diligent_views_with_identical_poses_are_refused(tiny_diligent, tmp_path, capsys):
    import shutil

    from lumimvs.datasets.diligent_mv import open_object

    root = tmp_path / "d"
    shutil.copytree(tiny_diligent, root)
    calib = root / "mvpmsData" / "eggPNG" / "Calib_Results.mat"
    open_object(root, "egg")
    mat = {k: v for k, v in scipy.io.loadmat(str(calib)).items() if not k.startswith("__")}
    mat["Rc_3"], mat["Tc_3"] = mat["Rc_1"], mat["Tc_1"]
    scipy.io.savemat(str(calib), mat)
    with pytest.raises(FormatError, match=r"Calib_Results\.mat: field 'Rc_3'.*same pose.*view 1"):
        open_object(root, "egg")
    capsys.readouterr()
    assert main(["diligent", "show", "--root", str(root), "--object", "egg"]) == 2
    assert "Rc_3" in capsys.readouterr().err
