"""The signed error field against a sphere whose points are moved radially by a known field plus noise."""

import numpy as np
import pytest
import trimesh

from lumimvs.errors import LumimvsError
from lumimvs.evaluate.error_field import by_elevation, field_at, signed_errors, smooth_part
from lumimvs.evaluate.geometry import sample_mesh_surface

R = 50.0


@pytest.fixture(scope="module")
def sphere():
    """Samples 0.25 mm apart on a sphere mesh of radius 50 mm (its facets sag by < 0.01 mm) and their normals."""
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=R)
    return sample_mesh_surface(mesh.vertices, mesh.faces, 0.25)


def moved_points(field, n=40_000, noise=0.2, seed=0):
    """Points on random directions at radius ``R + field(elevation, azimuth) + N(0, noise)``."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    el, az = np.arcsin(u[:, 2]), np.arctan2(u[:, 1], u[:, 0])
    f = field(el, az)
    e = f + rng.normal(0.0, noise, n)
    return u * (R + e)[:, None], f, e, el


def bias(el, az):
    return 0.6 * np.sin(2 * el)


def test_signed_errors_are_the_radial_offsets_and_far_points_are_left_out(sphere):
    S, N = sphere
    P, _, e, _ = moved_points(bias)
    P = np.vstack([P, [[0.0, 0.0, R + 10.0]]])  # 10 mm out: an outlier
    keep, s, n = signed_errors(P, S, N)
    assert keep[:-1].all() and not keep[-1]
    np.testing.assert_allclose(s, e, atol=0.02)  # + outside: a sign error would be off by 2|e|
    np.testing.assert_allclose(n, P[:-1] / np.linalg.norm(P[:-1], axis=1, keepdims=True), atol=0.04)  # a facet spans 0.04 rad


def test_smooth_part_is_the_field_and_the_rest_is_the_noise(sphere):
    S, N = sphere
    P, f, e, _ = moved_points(bias)
    _, s, _ = signed_errors(P, S, N)
    low = smooth_part(P, s, 3.0)  # ~36 points within 3 mm; the field moves < 0.08 mm over 3 mm
    assert np.sqrt(np.mean((low - f) ** 2)) < 0.06
    assert 0.17 < np.std(s - low) < 0.23  # the noise's 0.2
    with pytest.raises(LumimvsError, match="radius"):
        smooth_part(P, s, 0.0)


def test_fields_of_two_reconstructions_agree_when_they_share_the_bias(sphere):
    S, N = sphere
    at = S[::2000]
    fields = []
    for seed, field in ((1, bias), (2, bias), (3, lambda el, az: 0.6 * np.cos(3 * az) * np.cos(el))):
        P, _, _, _ = moved_points(field, seed=seed)
        _, s, _ = signed_errors(P, S, N)
        fields.append(field_at(P, s, at, 3.0))
    ok = np.isfinite(fields).all(0)
    assert ok.mean() > 0.95
    c = np.corrcoef(np.array(fields)[:, ok])
    assert c[0, 1] > 0.95 and abs(c[0, 2]) < 0.15, c
    assert np.isnan(field_at(P, s, [[0.0, 0.0, 3 * R]], 3.0)).all()  # no point near: NaN


def test_by_elevation_gives_each_bands_median_and_share_off(sphere):
    S, N = sphere
    P, f, e, el = moved_points(bias)
    _, s, n = signed_errors(P, S, N)
    rows = by_elevation(s, n, tau=0.5, step=30.0)
    assert [r["elevation_from"] for r in rows] == [-90, -60, -30, 0, 30, 60]
    deg, deg_facet = np.degrees(el), np.degrees(np.arcsin(n[:, 2]))
    for r in rows:
        exact = (deg >= r["elevation_from"]) & (deg < r["elevation_to"])
        assert r["points"] == pytest.approx(exact.sum(), rel=0.02)  # banded by the facet's normal
        m = (deg_facet >= r["elevation_from"]) & (deg_facet < r["elevation_to"])
        assert r["points"] == m.sum()
        assert r["median"] == pytest.approx(np.median(e[m]), abs=0.03)
        assert r["off"] == pytest.approx((np.abs(s[m]) > 0.5).mean(), abs=1e-12)
    assert rows[1]["median"] < -0.4 and rows[4]["median"] > 0.4  # sin(2 el) at -45 and +45 deg
