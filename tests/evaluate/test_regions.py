"""Completeness by region (``lumimvs.evaluate.regions``) on a torus, where each region is known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from lumimvs.errors import LumimvsError
from lumimvs.evaluate.regions import completeness_by_region, facing_inward

R, r = 30.0, 10.0


def _torus(n=20000, seed=0):
    """Points on a torus around the z axis (centre (5, -3, 20)), their outward normals, and the
    distance of each from the axis."""
    g = np.random.default_rng(seed)
    u, v = g.uniform(0, 2 * np.pi, n), g.uniform(0, 2 * np.pi, n)
    normal = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], 1)
    centre = np.stack([R * np.cos(u), R * np.sin(u), np.zeros(n)], 1)
    pts = centre + r * normal + np.array([5.0, -3.0, 20.0])
    return pts, normal, R + r * np.cos(v)


def test_the_inside_of_a_torus_faces_its_axis():
    pts, normal, rho = _torus()
    # the sampled centroid is ~0.1 mm off the axis; only samples within that of the tube's top
    # and bottom circles (rho = R) can be classed either way
    clear = np.abs(rho - R) > 0.5
    assert np.array_equal(facing_inward(pts, normal)[clear], (rho < R)[clear])


def test_a_reconstruction_of_the_upper_outer_half_is_complete_there_only():
    pts, normal, rho = _torus()
    upper_out = (pts[:, 2] > 20.0) & (rho > R)
    rows = completeness_by_region(pts[upper_out], pts, normal, tau=0.01, bands=2)
    by = {(row["side"], row["z_to"] > 20.5): row for row in rows}
    assert set(by) == {("in", False), ("in", True), ("out", False), ("out", True)}
    assert by["out", True]["completeness"] == pytest.approx(1.0, abs=0.01)
    for key in (("in", False), ("in", True), ("out", False)):
        assert by[key]["completeness"] < 0.01
    assert sum(row["samples"] for row in rows) == len(pts)
    assert by["in", False]["z_from"] == pytest.approx(10.0, abs=0.05)      # the tube's bottom, z = 20 - r
    assert by["in", False]["z_to"] == pytest.approx(20.0, abs=0.3)         # the median height


def test_bad_inputs_are_refused():
    pts, normal, _ = _torus(100)
    with pytest.raises(LumimvsError, match="normals"):
        completeness_by_region(pts, pts, normal[:50])
    with pytest.raises(LumimvsError, match="bands"):
        completeness_by_region(pts, pts, normal, bands=0)
