import json

import numpy as np
import pytest
import torch
from helpers import SMALL_CAPTURE as SMALL

from lumimvs.capture.format import load_capture
from lumimvs.capture.scenes import load_scene
from lumimvs.capture.simulate import SimulateConfig, build_pattern_sets, render_view, run
from lumimvs.errors import LumimvsError
from lumimvs.model import FeatureNet, NetworkConfig, save_model
from lumimvs.render import SurfacePoints, render_lumitexels
from lumimvs.rig import get_preset, rotation_z


def _points_from_gt(cap, v):
    """Object-frame surface points and normals of the mask pixels of view v, from the ground truth."""
    g = cap.root / "gt" / "views" / f"{v:02d}"
    depth, normal, mask = (np.load(g / f) for f in ("depth.npy", "normal.npy", "mask.npy"))
    vv, uu = np.nonzero(mask)
    cam = cap.rig.camera
    o, d = cam.pixel_rays(np.stack([uu, vv], 1).astype(float))
    z_dir = d @ cam.cam_from_world[2, :3]   # camera z of a unit ray
    x_world = o + d * (depth[vv, uu] / z_dir)[:, None]
    R = rotation_z(cap.theta(v))
    return x_world @ R, normal[vv, uu].astype(np.float64), (vv, uu)


def test_flat_lambertian_square_under_one_led_matches_closed_form(tmp_path):
    rig = get_preset("lightstage-lite")
    led = int(np.argmin(np.linalg.norm(rig.leds.positions - [0, 0, 357], axis=1)))  # top face, centre
    W = np.zeros((1, rig.n_leds))
    W[0, led] = 1.0
    np.save(tmp_path / "one.npy", W)
    scene = {"name": "square", "shape": {"type": "plane", "size": 80}, "size": 80, "center": [0, 0, 20], "smooth": False,
             "material": {"type": "uniform", "rho_d": [0.2, 0.5, 0.8], "rho_s": 0.0, "alpha_x": 0.1, "alpha_y": 0.1}}
    (tmp_path / "square.json").write_text(json.dumps(scene))
    out = tmp_path / "cap"
    run(SimulateConfig(scene=str(tmp_path / "square.json"), patterns=("matrix",), pattern_file=str(tmp_path / "one.npy"),
                       **{**SMALL, "views": 2}), out, progress=False)
    cap = load_capture(out)
    x, n, (vv, uu) = _points_from_gt(cap, 0)
    assert len(vv) > 500
    np.testing.assert_allclose(x[:, 2], 20.0, atol=1e-3)  # on the square
    photo = cap.photo(0, "matrix_00_pos")[vv, uu]       # radiance, RGB
    to_led = rig.leds.positions[led] - x                  # theta_0 = 0: object = world
    r = np.linalg.norm(to_led, axis=1)
    cos_i = to_led[:, 2] / r
    cos_e = to_led @ -rig.leds.normals[led] / r
    expected = np.array([0.2, 0.5, 0.8])[None] / np.pi * rig.leds.intensities[led] * (cos_e * cos_i / r**2)[:, None]
    np.testing.assert_allclose(photo, expected, rtol=2e-5)


def test_a_coated_square_under_one_led_matches_the_quadrature(tmp_path):
    """A plastic (``coat_ior``): the Lambertian closed form above times the coat's transmittance in
    and out and its scale, from the direct quadratures of ``lumimvs.render.coat``."""
    from lumimvs.errors import FormatError
    from lumimvs.render.coat import albedo_direct, internal_reflectance_direct

    rig = get_preset("lightstage-lite")
    led = int(np.argmin(np.linalg.norm(rig.leds.positions - [400, 0, 120], axis=1)))  # a side LED: oblique light
    W = np.zeros((1, rig.n_leds))
    W[0, led] = 1.0
    np.save(tmp_path / "one.npy", W)
    mat = {"type": "uniform", "rho_d": [0.2, 0.5, 0.8], "rho_s": 0.0, "alpha_x": 0.1, "alpha_y": 0.1, "coat_ior": 1.6}
    scene = {"name": "square", "shape": {"type": "plane", "size": 80}, "size": 80, "center": [0, 0, 20], "smooth": False,
             "material": mat}
    (tmp_path / "square.json").write_text(json.dumps(scene))
    out = tmp_path / "cap"
    run(SimulateConfig(scene=str(tmp_path / "square.json"), patterns=("matrix",), pattern_file=str(tmp_path / "one.npy"),
                       **{**SMALL, "views": 2}), out, progress=False)
    cap = load_capture(out)
    x, n, (vv, uu) = _points_from_gt(cap, 0)
    photo = cap.photo(0, "matrix_00_pos")[vv, uu]
    to_led = rig.leds.positions[led] - x
    r = np.linalg.norm(to_led, axis=1)
    cos_i, cos_e = to_led[:, 2] / r, to_led @ -rig.leds.normals[led] / r
    to_cam = rig.camera.center - x
    cos_o = to_cam[:, 2] / np.linalg.norm(to_cam, axis=1)
    coat = (albedo_direct(cos_i, 0.1, 1.6, transmit=True) * albedo_direct(cos_o, 0.1, 1.6, transmit=True)
            / (1.6**2 * (1 - internal_reflectance_direct(0.1, 1.6))))
    assert coat.max() < 0.8  # oblique light: the coat takes a quarter, far beyond the tolerance
    expected = np.array([0.2, 0.5, 0.8])[None] / np.pi * rig.leds.intensities[led] * (coat * cos_e * cos_i / r**2)[:, None]
    np.testing.assert_allclose(photo, expected, rtol=1e-2)
    with pytest.raises(FormatError, match="coat_ior"):
        load_scene({**scene, "material": {**mat, "coat_ior": 3.0}})


def test_rebuilt_measurements_equal_pattern_layer(tmp_path):
    rig = get_preset("lightstage-lite")
    torch.manual_seed(0)
    net = FeatureNet(NetworkConfig(n_leds=rig.n_leds))
    save_model(net, tmp_path / "model", {"rig_fingerprint": rig.fingerprint()})
    scene = {"name": "rough", "shape": {"type": "blob", "seed": 1}, "size": 100, "center": [0, 0, 45],
             "material": {"type": "uniform", "rho_d": [0.3, 0.4, 0.5], "rho_s": 1.0, "alpha_x": 0.3, "alpha_y": 0.2}}
    (tmp_path / "rough.json").write_text(json.dumps(scene))
    out = tmp_path / "cap"
    run(SimulateConfig(scene=str(tmp_path / "rough.json"), patterns=("model",), model=str(tmp_path / "model"),
                       **{**SMALL, "views": 2}), out, progress=False)
    cap = load_capture(out)
    v = 1
    meas = cap.measurements(v, "model")                          # (H, W, 3, 8)
    x, n, (vv, uu) = _points_from_gt(cap, v)
    mat = load_scene(str(tmp_path / "rough.json"), rig.working_volume).material.evaluate(x, n)
    pts = SurfacePoints(x, n, mat.tangent, mat.rho_d, mat.rho_s, mat.alpha_x, mat.alpha_y)
    lum = render_lumitexels(pts, rig, cap.theta(v), backend="reference")   # (P, 3, L)
    W = net.pattern_matrix().detach().numpy().astype(np.float64)
    expected = lum @ W.T                                          # (P, 3, 8)
    got = meas[vv, uu]
    scale = np.abs(expected).max(axis=(1, 2), keepdims=True)
    ok = scale[:, 0, 0] > 1e-6
    assert ok.sum() > 300
    assert np.max(np.abs(got - expected)[ok] / scale[ok]) < 1e-5


def test_resume_takes_a_model_with_the_same_patterns_and_refuses_other_patterns(tmp_path):
    """The capture's 'model' photos are those of its patterns: a model folder now holding a
    fine-tune with the same pattern layers resumes the capture, one with other patterns does not."""
    rig = get_preset("lightstage-lite")
    torch.manual_seed(0)
    net = FeatureNet(NetworkConfig(n_leds=rig.n_leds))
    card = {"rig_fingerprint": rig.fingerprint()}
    save_model(net, tmp_path / "model", card)
    cfg = SimulateConfig(scene="glossy-blob", patterns=("model",), model=str(tmp_path / "model"), **{**SMALL, "views": 2})
    out = tmp_path / "cap"
    run(cfg, out, progress=False)
    photo = next((out / "views" / "01").glob("pattern_00_pos*"))
    written = photo.stat().st_mtime_ns
    with torch.no_grad():
        next(net.sensitive_mlp.parameters()).mul_(1.5)            # another model, the same patterns
    save_model(net, tmp_path / "model", card, overwrite=True)
    run(cfg, out, progress=False)
    assert photo.stat().st_mtime_ns == written                    # resumed: nothing re-rendered
    with torch.no_grad():
        net.sensitive_patterns.weight[0, 0] += 1e-3
    save_model(net, tmp_path / "model", card, overwrite=True)
    with pytest.raises(LumimvsError, match="show the patterns of model weights"):
        run(cfg, out, progress=False)


def test_gt_depth_reprojects_between_views(small_capture):
    cap = load_capture(small_capture)
    scene = load_scene("glossy-blob", cap.rig.working_volume)
    cam = cap.rig.camera
    x0, _, (vv, uu) = _points_from_gt(cap, 0)
    R1 = rotation_z(cap.theta(1))
    uv1, z1 = cam.project(x0 @ R1.T)
    # cast view-1 rays at those pixels; where they hit the same point (not occluded), it reprojects exactly
    o, d = cam.pixel_rays(uv1)
    locs, ray_i, _ = scene.mesh.ray.intersects_location(np.broadcast_to(o @ R1, d.shape), d @ R1, multiple_hits=False)
    same = np.linalg.norm(locs - x0[ray_i], axis=1) < 0.05
    assert same.sum() > 0.3 * len(x0)
    uv0, _ = cam.project(locs[same] @ rotation_z(cap.theta(0)).T)
    np.testing.assert_allclose(uv0, np.stack([uu, vv], 1)[ray_i[same]], atol=0.01)


def test_shadows_darken_the_bottom_of_the_bowl():
    rig = get_preset("lightstage-lite", scale=1 / 32)
    scene = load_scene("concave-bowl", rig.working_volume)
    cfg = SimulateConfig(rig="lightstage-lite", scale=1 / 32, patterns=("fullon", "faces"), supersample=1)
    sets, names, Wp = build_pattern_sets(cfg, rig)
    lit = render_view(scene, rig, 0.0, Wp, SimulateConfig(**{**cfg.to_dict(), "shadows": False, "patterns": cfg.patterns}))
    shadowed = render_view(scene, rig, 0.0, Wp, cfg)
    # the lowest visible point of the bowl's inside
    vv, uu = np.nonzero(lit.mask)
    cam = rig.camera
    o, d = cam.pixel_rays(np.stack([uu, vv], 1).astype(float))
    x = o + d * (lit.depth[vv, uu] / (d @ cam.cam_from_world[2, :3]))[:, None]
    n = lit.normal[vv, uu]
    inner = np.sum(n[:, :2] * -x[:, :2], axis=1) > 0
    i = np.argmin(np.where(inner, x[:, 2], np.inf))
    assert x[i, 2] < scene.mesh.bounds[0, 2] + 10 and n[i, 2] > 0.9  # near the bottom, facing up
    r, c = vv[i], uu[i]
    for f in ("+x", "-x", "+y", "-y"):  # the walls of the bowl hide the side faces
        k = names.index(f"face_{f}")
        assert lit.photos[r, c, :, k].mean() > 0.01
        assert shadowed.photos[r, c, :, k].mean() < 0.1 * lit.photos[r, c, :, k].mean()
    top = names.index("face_+z")  # ... but not the top, seen through the opening
    assert shadowed.photos[r, c, :, top].mean() > 0.8 * lit.photos[r, c, :, top].mean()


def test_chunk_size_does_not_change_the_photos():
    # the renderer reuses one buffer across chunks; a short last chunk must not see stale rows
    rig = get_preset("lightstage-lite", scale=1 / 48)
    scene = load_scene("concave-bowl", rig.working_volume)
    base = dict(rig="lightstage-lite", scale=1 / 48, patterns=("fullon", "faces"), supersample=2)
    _, _, Wp = build_pattern_sets(SimulateConfig(**base), rig)
    one = render_view(scene, rig, 0.4, Wp, SimulateConfig(**base, chunk=100_000))
    many = render_view(scene, rig, 0.4, Wp, SimulateConfig(**base, chunk=37))
    assert one.n_samples > 37 * 3 and one.n_samples % 37
    np.testing.assert_allclose(many.photos, one.photos, rtol=1e-5, atol=1e-7 * one.photos.max())


def test_block_and_exact_shadows_agree():
    rig = get_preset("lightstage-lite", scale=1 / 48)
    scene = load_scene("concave-bowl", rig.working_volume)
    base = dict(rig="lightstage-lite", scale=1 / 48, patterns=("fullon",), supersample=1)
    _, _, Wp = build_pattern_sets(SimulateConfig(**base), rig)
    exact = render_view(scene, rig, 0.0, Wp, SimulateConfig(**base, shadow_cell_mm=0.0)).photos[..., 0]
    block = render_view(scene, rig, 0.0, Wp, SimulateConfig(**base, shadow_cell_mm=80.0)).photos[..., 0]
    # stated tolerance: full-on photos within 3 % on average and 15 % at the worst pixel of the object
    m = exact.sum(-1) > 0
    rel = np.abs(block - exact)[m].sum(-1) / exact[m].sum(-1)
    assert rel.mean() < 0.03 and np.quantile(rel, 0.99) < 0.15, (rel.mean(), rel.max())


def test_resume_skips_finished_views_and_is_deterministic(tmp_path):
    cfg = SimulateConfig(scene="glossy-blob", patterns=("fullon",), **{**SMALL, "noise": True, "file_type": "png", "views": 3})
    out = run(cfg, tmp_path / "cap", progress=False)
    first = (out / "views/01/fullon.png").read_bytes()
    (out / "views/01/.complete").unlink()
    (out / "views/01/fullon.png").unlink()
    mtime = (out / "views/02/fullon.png").stat().st_mtime_ns
    run(cfg, out, progress=False)
    assert (out / "views/01/fullon.png").read_bytes() == first           # same noise, same bytes
    assert (out / "views/02/fullon.png").stat().st_mtime_ns == mtime      # finished view not redone
    other = SimulateConfig(**{**cfg.to_dict(), "patterns": ("fullon",), "seed": 5})
    with pytest.raises(Exception, match=r"other settings \(seed: 0 -> 5\)"):
        run(other, out, progress=False)
    # the chunk size does not change the photos, so a resume may pick another
    run(SimulateConfig(**{**cfg.to_dict(), "patterns": ("fullon",), "chunk": 7}), out, progress=False)


def test_gt_samples_are_on_the_surface_and_seen_twice(small_capture):
    import trimesh
    from scipy.spatial import cKDTree

    pts = np.asarray(trimesh.load(small_capture / "gt" / "samples.ply").vertices)
    mesh = trimesh.load(small_capture / "gt" / "mesh.ply")
    assert len(pts) > 1000
    # on the surface: within the spacing of a very dense sampling of the mesh
    dense, _ = trimesh.sample.sample_surface(mesh, 1_000_000, seed=1)
    dist, _ = cKDTree(dense).query(pts)
    assert dist.max() < 0.6
    # the bottom of the blob faces away from the elevated camera in every view: no samples there
    assert pts[:, 2].min() > mesh.bounds[0, 2] + 2


def test_threaded_shadow_rays_equal_one_call():
    import numba

    from lumimvs.capture.shadows import intersects_any

    rig = get_preset("lightstage-lite", scale=1 / 32)
    scene = load_scene("concave-bowl", rig.working_volume)
    rng = np.random.default_rng(0)
    o = rng.normal(size=(200_000, 3)) * 20
    d = rng.normal(size=(200_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    one = scene.mesh.ray.intersects_any(o, d)
    before = numba.get_num_threads()
    numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
    try:
        np.testing.assert_array_equal(intersects_any(scene.mesh.ray, o, d), one)
    finally:
        numba.set_num_threads(before)
    assert 0.05 < one.mean() < 0.95


def test_supersample_all_is_the_box_filter_of_a_finer_camera():
    """Every object pixel averaged over 2 x 2 sub-pixel rays = the mean of the 2 x 2 pixels of a camera
    with twice the resolution (their centres are the sub-pixel positions), inside the object."""
    coarse, fine = get_preset("lightstage-lite", scale=0.02), get_preset("lightstage-lite", scale=0.04)
    assert (fine.camera.width, fine.camera.height) == (2 * coarse.camera.width, 2 * coarse.camera.height)
    scene = load_scene("brushed-torus", coarse.working_volume)
    base = dict(rig="lightstage-lite", patterns=("fullon", "faces"), shadows=False)
    _, _, Wp = build_pattern_sets(SimulateConfig(**base), coarse)
    box = render_view(scene, coarse, 0.3, Wp, SimulateConfig(**base, supersample=2, supersample_all=True))
    centre = render_view(scene, coarse, 0.3, Wp, SimulateConfig(**base, supersample=2))
    hi = render_view(scene, fine, 0.3, Wp, SimulateConfig(**base, supersample=1))
    H, W = box.mask.shape
    blocks = hi.photos.reshape(H, 2, W, 2, *hi.photos.shape[2:])
    full = hi.mask.reshape(H, 2, W, 2).all(axis=(1, 3))
    assert full.sum() > 50
    np.testing.assert_allclose(box.photos[full], blocks.mean(axis=(1, 3))[full], rtol=1e-4, atol=1e-6 * box.photos.max())
    assert np.abs(centre.photos[full] - box.photos[full]).max() > 0.01 * box.photos.max()  # it changes something
    np.testing.assert_array_equal(box.mask, centre.mask)


def test_supersample_all_without_sub_pixel_rays_is_refused(tmp_path):
    with pytest.raises(Exception, match="supersample must be >= 1, and >= 2 with supersample_all"):
        run(SimulateConfig(**{**SMALL, "supersample": 1, "supersample_all": True}), tmp_path / "cap", progress=False)
    assert not (tmp_path / "cap").exists()


@pytest.mark.parametrize("spec,match", [("", "empty scene name"), ("  ", "empty scene name"),
                                        ("no-such-scene", "no-such-scene: no such scene file")])
def test_a_missing_scene_is_named(spec, match):
    from lumimvs.errors import LumimvsError

    with pytest.raises(LumimvsError, match=match):
        load_scene(spec)


def test_ground_truth_files_do_not_depend_on_what_ran_before(small_capture, tmp_path):
    """A capture resumed with every view done writes its ground truth without rendering first: the
    same bytes as the capture that rendered (trimesh writes normals only once they are computed)."""
    import shutil

    from lumimvs.capture.ground_truth import write_surface_ground_truth

    cap = load_capture(small_capture)
    gt = tmp_path / "gt"
    shutil.copytree(small_capture / "gt" / "views", gt / "views")
    write_surface_ground_truth(load_scene("glossy-blob", cap.rig.working_volume), cap.rig, gt)
    for name in ("mesh.ply", "samples.ply"):
        assert (gt / name).read_bytes() == (small_capture / "gt" / name).read_bytes(), name
