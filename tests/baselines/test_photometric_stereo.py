import numpy as np

from lumimvs.baselines.photometric_stereo import face_light_vectors, led_blocks, solve_albedo_normal
from lumimvs.render import SurfacePoints, render_lumitexels
from lumimvs.rig import get_preset


def test_face_lighting_is_linear_in_the_normal_when_the_face_is_above_the_horizon(rng):
    rig = get_preset("lightstage-lite")
    x = np.array([[10.0, -5.0, 40.0]])
    L = face_light_vectors(rig, x, blocks=led_blocks(rig, per_side=16))[0]   # lite rig: blocks = LEDs
    face = rig.leds.layout.face_index()
    for f, n in ((4, [0.0, 0, 1]), (1, [-1.0, 0, 0])):      # the top face from above, the camera wall (-x)
        n = np.array(n)
        pt = SurfacePoints(x, n[None], np.array([[0.0, 1, 0]]) if f == 4 else np.array([[0.0, 0, 1]]),
                           np.ones(1), np.zeros(1), np.full(1, 0.1), np.full(1, 0.1))
        c = render_lumitexels(pt, rig, 0.0, backend="reference")[0]
        assert np.isclose(c[face == f].sum(), L[f] @ n / np.pi, rtol=1e-9)


def test_lambertian_points_recover_normal_and_albedo(rng):
    rig = get_preset("lightstage-lite")
    P = 300
    x = rng.uniform([-40, -40, 10], [40, 40, 80], (P, 3))
    # normals within 50 degrees of the camera direction, so that most faces light them
    to_cam = rig.camera.center - x
    to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
    n = to_cam + 0.5 * rng.normal(size=(P, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t = np.cross(n, [0.0, 0, 1])
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    rho = rng.uniform(0.2, 0.9, (P, 3))
    pts = SurfacePoints(x, n, t, rho, np.zeros(P), np.full(P, 0.2), np.full(P, 0.2))
    lum = render_lumitexels(pts, rig, 0.0)                 # (P, 3, L)
    face = rig.leds.layout.face_index()
    b = np.stack([lum[:, :, face == f].sum(axis=2) for f in range(6)], axis=1)   # (P, 6, 3)
    rho_hat, n_hat = solve_albedo_normal(rig, b, x)
    err = np.degrees(np.arccos(np.clip(np.sum(n_hat * n, axis=1), -1, 1)))
    assert np.median(err) < 1 and np.quantile(err, 0.9) < 3, (np.median(err), np.quantile(err, 0.9))
    rel = np.abs(rho_hat - rho) / rho
    assert np.median(rel) < 0.02
