import numpy as np
import pytest

from lumimvs.render import render_lumitexels
from lumimvs.render.sampling import (
    SamplingConfig,
    facing_camera,
    interreflection_term,
    led_directions_object_frame,
    neighbours,
    occluder_visibility,
    random_occluders,
    sample_points,
    sample_training_batch,
)
from lumimvs.rig import get_preset, rotation_z

RIG = get_preset("lightstage-lite")


def test_batch_is_reproducible_and_shaped():
    a = sample_training_batch(RIG, 25, np.random.default_rng(7))
    b = sample_training_batch(RIG, 25, np.random.default_rng(7))
    c = sample_training_batch(RIG, 25, np.random.default_rng(8))
    assert a.lumitexels.shape == (25, 2, RIG.n_leds) and a.lumitexels.dtype == np.float32
    assert a.view_spec.shape == (25, 2, 2)
    np.testing.assert_array_equal(a.lumitexels, b.lumitexels)
    np.testing.assert_array_equal(a.theta, b.theta)
    assert not np.array_equal(a.lumitexels, c.lumitexels)


def test_both_views_face_the_camera_and_render_matches():
    batch = sample_training_batch(RIG, 200, np.random.default_rng(0))
    assert facing_camera(batch.points, batch.theta, RIG.camera.center).all()
    # independent check of visibility: n . w_o in the world frame at each angle
    for j in range(2):
        R = rotation_z(batch.theta[:, j])
        n = np.einsum("kij,kj->ki", R, batch.points.normal)
        x = np.einsum("kij,kj->ki", R, batch.points.position)
        assert np.all(np.sum(n * (RIG.camera.center - x), axis=1) > 0)
        np.testing.assert_array_equal(batch.lumitexels[:, j], render_lumitexels(batch.points, RIG, batch.theta[:, j]))
    assert np.all(batch.lumitexels.max(axis=2) > 0)
    np.testing.assert_allclose(batch.view_spec[..., 0], np.cos(batch.theta), atol=1e-7)


def test_parameter_distribution():
    pts = sample_points(np.random.default_rng(3), 20000, RIG)
    lo, hi = RIG.working_volume
    assert np.all(pts.position >= lo) and np.all(pts.position <= hi)
    np.testing.assert_allclose(np.linalg.norm(pts.normal, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(np.sum(pts.normal * pts.tangent, axis=1), 0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pts.tangent, axis=1), 1, atol=1e-12)
    assert abs(pts.normal.mean(axis=0)).max() < 0.03  # uniform on the sphere
    a = np.stack([pts.alpha_x, pts.alpha_y], 1)
    assert a.min() >= 0.006 and a.max() <= 0.5
    assert not np.any(np.all(a > 0.35, axis=1))
    # log-uniform: the median of log alpha is near the middle of the (truncated) range
    assert abs(np.median(np.log(pts.alpha_x)) - np.log(np.sqrt(0.006 * 0.5))) < 0.15
    assert 0 <= pts.rho_d.min() and pts.rho_d.max() <= 1 and pts.rho_s.max() <= 10
    assert abs(pts.rho_s.mean() - 5) < 0.15


def test_noise_option():
    clean = sample_training_batch(RIG, 50, np.random.default_rng(1))
    noisy = sample_training_batch(RIG, 50, np.random.default_rng(1), SamplingConfig(noise_sigma=0.05))
    # same points, same views (the noise is drawn after everything else)
    np.testing.assert_array_equal(clean.theta, noisy.theta)
    ratio = noisy.lumitexels[clean.lumitexels > 1e-6] / clean.lumitexels[clean.lumitexels > 1e-6]
    assert abs(ratio.mean() - 1) < 0.005 and abs(ratio.std() - 0.05) < 0.005


def test_occluder_visibility_matches_object_frame_definition():
    rng = np.random.default_rng(4)
    pts = sample_points(rng, 30, RIG)
    theta = rng.uniform(0, 2 * np.pi, 30)
    axis = rng.normal(size=(30, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    offset = rng.uniform(-0.8, 0.8, 30)
    cos = np.einsum("pli,pi->pl", led_directions_object_frame(pts, theta, RIG), axis)
    vis = occluder_visibility(pts, theta, RIG, axis, offset)
    clear = np.abs(cos - offset[:, None]) > 1e-5  # float32 kernel: ties are either way
    np.testing.assert_array_equal(vis[clear], (cos <= offset[:, None])[clear].astype(np.float32))
    assert 0.2 < vis.mean() < 0.8


def test_occlusion_hides_one_object_frame_cap_in_both_views():
    clean = SamplingConfig()
    batch = sample_training_batch(RIG, 60, np.random.default_rng(2), SamplingConfig(occlusion=0.5))
    assert sample_training_batch(RIG, 5, np.random.default_rng(2), clean).occluder_axis is None
    has = batch.occluder_offset < 1
    assert 15 < has.sum() < 45  # about half of the points
    for j in range(2):
        full = render_lumitexels(batch.points, RIG, batch.theta[:, j])
        cos = np.einsum("pli,pi->pl", led_directions_object_frame(batch.points, batch.theta[:, j], RIG), batch.occluder_axis)
        hidden = cos > batch.occluder_offset[:, None]
        clear = np.abs(cos - batch.occluder_offset[:, None]) > 1e-5
        np.testing.assert_array_equal(batch.lumitexels[:, j][clear], np.where(hidden, 0, full)[clear])
        # the camera is never behind the occluder
        R = rotation_z(batch.theta[:, j])
        to_cam = RIG.camera.center - np.einsum("kij,kj->ki", R, batch.points.position)
        to_cam = np.einsum("kji,kj->ki", R, to_cam / np.linalg.norm(to_cam, axis=1, keepdims=True))
        assert np.all(np.sum(to_cam * batch.occluder_axis, axis=1) <= batch.occluder_offset)
    lost = 1 - batch.lumitexels[has].sum(axis=2) / np.stack(
        [render_lumitexels(batch.points, RIG, batch.theta[:, j]) for j in range(2)], 1)[has].sum(axis=2)
    assert lost.max() > 0.3  # the occluders take real light away, not only grazing LEDs


def test_random_occluders_spare_the_camera():
    rng = np.random.default_rng(5)
    cam = rng.normal(size=(500, 2, 3))
    cam /= np.linalg.norm(cam, axis=2, keepdims=True)
    axis, offset, occluded = random_occluders(rng, cam, 0.7)
    assert 0.6 < occluded.mean() < 0.76  # binomial(500, 0.7), less the few redrawn too often
    assert np.all(np.einsum("pvi,pi->pv", cam[occluded], axis[occluded]) <= offset[occluded, None])
    assert np.all(offset[~occluded] > 1) and np.all(np.abs(offset[occluded]) <= 0.8)


def test_metal_share_redraws_that_share_from_the_metal_prior():
    plain = sample_points(np.random.default_rng(5), 20000, RIG)
    mixed = sample_points(np.random.default_rng(5), 20000, RIG, SamplingConfig(metal_share=0.3))
    np.testing.assert_array_equal(plain.normal, mixed.normal)  # only the materials are redrawn
    metal = (mixed.rho_d != plain.rho_d)
    assert abs(metal.mean() - 0.3) < 0.015
    assert mixed.rho_d[metal].max() <= 0.1 and mixed.rho_s[metal].min() >= 1
    assert mixed.alpha_x[metal].max() <= 0.05 and mixed.alpha_y[metal].min() >= 0.1
    assert abs(np.median(np.log(mixed.alpha_y[metal])) - np.log(np.sqrt(0.1 * 0.5))) < 0.05  # log-uniform
    np.testing.assert_array_equal(mixed.alpha_x[~metal], plain.alpha_x[~metal])
    # by the paper's generator, such materials are ~3.5 % of the points
    paper = (plain.rho_d <= 0.1) & (plain.rho_s >= 1) & (
        ((plain.alpha_x <= 0.05) & (plain.alpha_y >= 0.1)) | ((plain.alpha_y <= 0.05) & (plain.alpha_x >= 0.1)))
    assert 0.025 < paper.mean() < 0.045


def test_max_pair_angle_keeps_pairs_within_the_gap_and_visible():
    free = sample_training_batch(RIG, 400, np.random.default_rng(3))
    near = sample_training_batch(RIG, 400, np.random.default_rng(3), SamplingConfig(max_pair_angle=30))
    def gap(theta):  # wrapped turntable angle between the two views, degrees
        d = np.abs(np.angle(np.exp(1j * (theta[:, 1] - theta[:, 0]))))
        return np.rad2deg(d)
    assert gap(near.theta).max() <= 30 + 1e-9
    assert gap(free.theta).max() > 90  # the paper's generator draws pairs far apart
    assert 10 < np.median(gap(near.theta)) < 20  # uniform within +-30 deg: median |gap| ~15
    assert facing_camera(near.points, near.theta, RIG.camera.center).all()
    for j in range(2):
        np.testing.assert_array_equal(near.lumitexels[:, j], render_lumitexels(near.points, RIG, near.theta[:, j]))
    # None is the paper's generator, bit for bit
    same = sample_training_batch(RIG, 400, np.random.default_rng(3), SamplingConfig(max_pair_angle=None))
    np.testing.assert_array_equal(same.lumitexels, free.lumitexels)


def test_neighbours_lie_on_the_sphere_through_the_anchor():
    rng = np.random.default_rng(2)
    anchor = sample_points(rng, 500, RIG)
    offset = rng.uniform(-3, 3, size=(500, 2))
    curv = rng.uniform(-0.1, 0.1, 500)
    curv[:50] = 0.0
    nb = neighbours(anchor, offset, curv)
    s = np.linalg.norm(offset, axis=1)
    # the sphere's centre is behind the anchor by 1 / curvature; the neighbour is on it, its normal radial
    c = anchor.position[50:] - anchor.normal[50:] / curv[50:, None]
    r = nb.position[50:] - c
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 1 / np.abs(curv[50:]), rtol=1e-9)
    np.testing.assert_allclose(nb.normal[50:], r * curv[50:, None], atol=1e-9)
    # geodesic distance s: the angle between the normals is s * |curvature|
    cosang = np.clip(np.sum(nb.normal * anchor.normal, axis=1), -1, 1)
    np.testing.assert_allclose(np.arccos(cosang)[50:], s[50:] * np.abs(curv[50:]), atol=1e-6)
    # curvature 0: the tangent plane, the anchor's normal, distance s
    np.testing.assert_allclose(nb.normal[:50], anchor.normal[:50], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(nb.position[:50] - anchor.position[:50], axis=1), s[:50], rtol=1e-9)
    assert np.allclose(np.sum(nb.tangent * nb.normal, axis=1), 0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(nb.tangent, axis=1), 1, rtol=1e-9)
    np.testing.assert_array_equal(nb.alpha_x, anchor.alpha_x)
    # a convex patch bends away from the normal: the neighbour sits below the anchor's tangent plane
    d = np.sum((nb.position - anchor.position) * anchor.normal, axis=1)
    assert np.all(d[50:][curv[50:] > 0] < 0) and np.all(d[50:][curv[50:] < 0] > 0)


def test_cluster_batches_share_material_and_views_and_stay_close():
    cfg = SamplingConfig(cluster_size=5, cluster_radius=2.0, max_pair_angle=40)
    batch = sample_training_batch(RIG, 25, np.random.default_rng(4), cfg)
    assert batch.lumitexels.shape == (25, 2, RIG.n_leds)
    assert facing_camera(batch.points, batch.theta, RIG.camera.center).all()
    for c in range(5):
        rows = slice(5 * c, 5 * c + 5)
        np.testing.assert_array_equal(batch.theta[rows], np.repeat(batch.theta[5 * c][None], 5, axis=0))
        np.testing.assert_array_equal(batch.points.rho_s[rows], batch.points.rho_s[5 * c])
        # chord <= geodesic radius
        assert np.linalg.norm(batch.points.position[rows] - batch.points.position[5 * c], axis=1).max() <= 2.0 + 1e-9
    anchors = batch.points.position[::5]
    assert np.linalg.norm(anchors[:, None] - anchors[None], axis=-1)[np.triu_indices(5, 1)].min() > 2.0
    for j in range(2):
        np.testing.assert_array_equal(batch.lumitexels[:, j], render_lumitexels(batch.points, RIG, batch.theta[:, j]))
    # k not a multiple of the cluster size: the last cluster is cut short
    assert sample_training_batch(RIG, 7, np.random.default_rng(4), SamplingConfig(cluster_size=3)).lumitexels.shape[0] == 7


def test_domain_randomisation_options_match_their_formulas():
    """LED calibration gain, camera gain per view and the smooth interreflection term, each drawn
    after the rendering: the same seed without them gives the clean batch they act on."""
    cfg = SamplingConfig(led_gain_sigma=0.1, view_gain_sigma=0.05, interreflection=0.5, interreflection_strength=0.3)
    clean = sample_training_batch(RIG, 12, np.random.default_rng(3))
    b = sample_training_batch(RIG, 12, np.random.default_rng(3), cfg)
    np.testing.assert_array_equal(b.theta, clean.theta)
    np.testing.assert_array_equal(b.points.position, clean.points.position)
    # the reference: per point and view, by explicit loops
    centre = np.mean(RIG.working_volume, axis=0)
    want = np.empty_like(clean.lumitexels, dtype=np.float64)
    for i in range(12):
        for v in range(2):
            c = clean.lumitexels[i, v].astype(np.float64)
            a_world = rotation_z(b.theta[i, v]) @ b.bounce_axis[i]
            bounce = np.zeros_like(c)
            for l in range(RIG.n_leds):
                d = RIG.leds.positions[l] - centre
                bounce[l] = 4.0 * max(0.0, float(d @ a_world) / np.linalg.norm(d))
            want[i, v] = (c + b.bounce_strength[i] * c.mean() * bounce) * b.led_gain * b.view_gain[i, v]
    np.testing.assert_allclose(b.lumitexels, want, rtol=2e-5, atol=1e-9)
    assert b.led_gain.shape == (RIG.n_leds,) and b.view_gain.shape == (12, 2)
    assert 0.05 < np.std(b.led_gain) < 0.15 and np.all(b.led_gain >= 0)
    assert np.all((b.bounce_strength >= 0) & (b.bounce_strength <= 0.3))
    lit = b.bounce_strength > 0
    assert 0 < lit.sum() < 12  # a share of the points, not all
    # the term is smooth in LED space: a cosine lobe, zero on half the LEDs
    term = b.lumitexels[lit][:, 0] / (b.led_gain * b.view_gain[lit][:, :1]) - clean.lumitexels[lit][:, 0]
    assert np.mean(term <= 1e-9) > 0.3
    # off: no extra fields and the old stream
    assert clean.led_gain is None and clean.view_gain is None and clean.bounce_axis is None


def test_led_position_jitter_renders_with_the_moved_leds():
    """The batch's lumitexels are those of the same points lit by LEDs moved by ``led_offset``,
    rendered by the float64 reference from a rig built by hand."""
    from lumimvs.rig import Rig
    from lumimvs.rig.leds import LedArray

    b = sample_training_batch(RIG, 12, np.random.default_rng(3), SamplingConfig(led_position_sigma=3.0))
    assert b.led_offset.shape == (RIG.n_leds, 3) and 2.7 < np.std(b.led_offset) < 3.3
    leds = RIG.leds
    moved = Rig(LedArray(leds.positions + b.led_offset, leds.normals, leds.intensities, leds.profile, leds.layout),
                RIG.camera, RIG.turntable, RIG.working_volume, RIG.radiometric_scale)
    for v in range(2):
        want = render_lumitexels(b.points, moved, b.theta[:, v], backend="reference").reshape(12, -1)
        np.testing.assert_allclose(b.lumitexels[:, v], want, rtol=1e-4, atol=1e-6 * want.max())
        at_rig = render_lumitexels(b.points, RIG, b.theta[:, v], backend="reference").reshape(12, -1)
        assert np.abs(at_rig - want).max() > 1e-3 * want.max()  # 3 mm moves the lumitexels
    assert sample_training_batch(RIG, 12, np.random.default_rng(3)).led_offset is None


def test_square_leds_match_a_fine_grid_of_point_leds():
    """``led_size``: a batch lit by 40 mm square LEDs (the lite rig's pitch; 16 stratified samples
    each) against the same points lit by a 12 x 12 grid of point LEDs over each square, with the
    tangents built here; point LEDs are 15 % off on these glossy points."""
    from lumimvs.rig import Rig
    from lumimvs.rig.leds import LedArray

    smooth = dict(alpha_range=(0.05, 0.2), working_volume=((-20, -20, 20), (20, 20, 60)))
    cfg = SamplingConfig(led_size=40.0, led_size_samples=16, **smooth)
    b = sample_training_batch(RIG, 10, np.random.default_rng(2), cfg)
    point = sample_training_batch(RIG, 10, np.random.default_rng(2), SamplingConfig(**smooth))
    np.testing.assert_array_equal(b.points.position, point.points.position)
    leds, g = RIG.leds, 12
    n = leds.normals
    t1 = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    u = ((np.arange(g) + 0.5) / g - 0.5) * 40.0
    grid = [leds.positions + a * t1 + c * t2 for a in u for c in u]
    fine = Rig(LedArray(np.concatenate(grid), np.tile(n, (g * g, 1)), np.tile(leds.intensities / g**2, g * g), leds.profile),
               RIG.camera, RIG.turntable, RIG.working_volume, RIG.radiometric_scale)
    for v in range(2):
        want = render_lumitexels(b.points, fine, b.theta[:, v], backend="reference").reshape(10, g * g, -1).sum(1)
        rel = np.linalg.norm(b.lumitexels[:, v] - want, axis=1) / np.linalg.norm(want, axis=1)
        rel_point = np.linalg.norm(point.lumitexels[:, v] - want, axis=1) / np.linalg.norm(want, axis=1)
        assert np.median(rel) < 0.04 and np.median(rel) < 0.3 * np.median(rel_point), (rel, rel_point)
    with pytest.raises(ValueError, match="square number"):
        sample_training_batch(RIG, 4, np.random.default_rng(2), SamplingConfig(led_size=5.0, led_size_samples=3))


def test_interreflection_lobe_averages_to_its_strength():
    rng = np.random.default_rng(0)
    lum = np.full((200, 2, RIG.n_leds), 2.0, np.float32)
    theta = rng.uniform(0, 2 * np.pi, (200, 2))
    axis = rng.normal(size=(200, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    t = interreflection_term(lum, theta, RIG, axis, np.full(200, 0.25))
    # over random axes the lobe's LED mean is ~1, so the added mean is ~ s * mean(c) = 0.5
    assert abs(t.mean() - 0.5) < 0.05


def test_conductor_share_redraws_that_share_as_metals():
    from lumimvs.render.fresnel import metal_channels, normal_reflectance
    from lumimvs.render.sampling import sample_points_with_fresnel

    plain = sample_points(np.random.default_rng(5), 20000, RIG)
    cfg = SamplingConfig(conductor_share=0.3, conductor_rho_s_range=(0.5, 1.0))
    pts, fres = sample_points_with_fresnel(np.random.default_rng(5), 20000, RIG, cfg)
    np.testing.assert_array_equal(plain.normal, pts.normal)  # only the materials are redrawn
    metal = fres.eta > 0
    assert abs(metal.mean() - 0.3) < 0.015
    table = {tuple(v) for v in metal_channels().astype(np.float32)}
    assert {tuple(v) for v in np.stack([fres.eta, fres.k], 1)[metal].astype(np.float32)} == table  # all 30, none else
    assert pts.rho_d[metal].max() <= 0.05 and pts.rho_s[metal].min() >= 0.5
    np.testing.assert_array_equal(pts.alpha_x, plain.alpha_x)  # no conductor_alpha_range: roughness as drawn
    np.testing.assert_array_equal(pts.rho_s[~metal], plain.rho_s[~metal])
    assert np.all(fres.f0[~metal] == 0.04) and np.all(fres.k[~metal] == 0)
    # Schlick's variant: the same metals' normal reflectance as F0, no complex IOR
    cfg_s = SamplingConfig(conductor_share=0.3, conductor_fresnel="schlick", conductor_alpha_range=(0.05, 0.2))
    pts_s, fres_s = sample_points_with_fresnel(np.random.default_rng(5), 20000, RIG, cfg_s)
    schlick = fres_s.f0 != 0.04
    assert abs(schlick.mean() - 0.3) < 0.015 and np.all(fres_s.eta == 0)
    assert np.all(np.isin(fres_s.f0[schlick].astype(np.float32), normal_reflectance(*metal_channels().T).astype(np.float32)))
    assert pts_s.alpha_y[schlick].min() >= 0.05 and pts_s.alpha_y[schlick].max() <= 0.2
    with pytest.raises(ValueError, match="sample_points_with_fresnel"):
        sample_points(np.random.default_rng(5), 10, RIG, cfg)


def test_exact_dielectric_share_draws_iors_in_the_range():
    from lumimvs.render.sampling import sample_points_with_fresnel

    cfg = SamplingConfig(conductor_share=0.2, exact_dielectric_share=0.5, dielectric_ior_range=(1.3, 1.8))
    _, fres = sample_points_with_fresnel(np.random.default_rng(9), 20000, RIG, cfg)
    metal, exact = fres.k > 0, (fres.eta > 0) & (fres.k == 0)
    assert abs(metal.mean() - 0.2) < 0.015 and abs(exact.mean() - 0.8 * 0.5) < 0.015
    assert fres.eta[exact].min() >= 1.3 and fres.eta[exact].max() <= 1.8
    assert abs(fres.eta[exact].mean() - 1.55) < 0.01  # uniform


def test_batch_with_conductors_renders_their_fresnel():
    from lumimvs.render.fresnel import Fresnel

    cfg = SamplingConfig(conductor_share=1.0, cluster_size=4)
    batch = sample_training_batch(RIG, 12, np.random.default_rng(2), cfg)
    assert np.all(batch.fresnel.k > 0)
    for c in range(3):  # a cluster shares its anchor's metal
        assert len({(batch.fresnel.eta[i], batch.fresnel.k[i]) for i in range(4 * c, 4 * c + 4)}) == 1
    both = Fresnel.concat([batch.fresnel, batch.fresnel])
    pts = batch.points.take(np.r_[np.arange(12), np.arange(12)])
    want = render_lumitexels(pts, RIG, np.concatenate([batch.theta[:, 0], batch.theta[:, 1]]), fresnel=both)
    np.testing.assert_array_equal(batch.lumitexels, np.stack([want[:12], want[12:]], 1))
    # a metal is ~20 x brighter at normal incidence than Schlick at 0.04 with the same scale
    plain = render_lumitexels(pts, RIG, np.concatenate([batch.theta[:, 0], batch.theta[:, 1]]))
    assert np.median(want.max(1) / np.maximum(plain.max(1), 1e-12)) > 5
    # the default keeps its stream: the same batch as without the options
    a = sample_training_batch(RIG, 8, np.random.default_rng(4))
    b = sample_training_batch(RIG, 8, np.random.default_rng(4), SamplingConfig(conductor_share=0.0))
    np.testing.assert_array_equal(a.lumitexels, b.lumitexels)
    assert a.fresnel is None


def test_correlated_masking_share_flags_points_of_every_kind():
    from lumimvs.render.sampling import sample_points_with_fresnel

    cfg = SamplingConfig(conductor_share=0.3, coat_share=0.3, correlated_masking_share=0.4)
    _, fres = sample_points_with_fresnel(np.random.default_rng(6), 20000, RIG, cfg)
    assert abs(fres.correlated.mean() - 0.4) < 0.015
    for kind in (fres.k > 0, fres.coat, (fres.k == 0) & ~fres.coat):
        assert abs(fres.correlated[kind].mean() - 0.4) < 0.03
    _, fres0 = sample_points_with_fresnel(np.random.default_rng(6), 20000, RIG, SamplingConfig(conductor_share=0.3, coat_share=0.3))
    np.testing.assert_array_equal(fres.eta, fres0.eta)
    assert not fres0.correlated.any()
