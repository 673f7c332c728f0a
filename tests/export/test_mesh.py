"""Mesh metrics on an analytic case, and ``lumimvs mesh``."""

import json

import numpy as np
import pytest
import trimesh

from lumimvs.cli import main
from lumimvs.evaluate.mesh_metrics import evaluate_mesh


def _sphere_points(radius, n=100_000):
    """Fibonacci points on a sphere (nearly uniform, ~0.1 mm apart for r = 10 mm)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5 ** 0.5) * i
    s = np.sqrt(1 - z * z)
    return radius * np.stack([s * np.cos(phi), s * np.sin(phi), z], 1)


@pytest.mark.parametrize("offset", [0.3, 0.7])
def test_sphere_against_a_larger_sphere(offset):
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=10.0)
    m = evaluate_mesh(mesh.vertices, mesh.faces, _sphere_points(10.0 + offset), taus=[0.5, 1.0], spacing=0.1)
    # every distance is the offset (less the icosphere's faceting, < 0.01 mm, and the sampling)
    assert m["chamfer"] == pytest.approx(offset, abs=0.02)
    assert m["mean_dist_rec_to_gt"] == pytest.approx(offset, abs=0.02)
    assert m["mean_dist_gt_to_rec"] == pytest.approx(offset, abs=0.03)
    assert m["fscore"] == ([1.0, 1.0] if offset < 0.5 else [0.0, 1.0])


def test_accuracy_is_area_weighted():
    big = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    small = trimesh.creation.icosphere(subdivisions=4, radius=5.0)   # as many vertices, a quarter of the area
    small.apply_translation([100.0, 0, 0])                           # far from the ground truth
    both = trimesh.util.concatenate([big, small])
    m = evaluate_mesh(both.vertices, both.faces, _sphere_points(10.0), taus=0.5, spacing=0.1)
    assert m["accuracy"] == pytest.approx(100 / 125, abs=0.01)       # area share, not the vertices' 1/2
    assert m["completeness"] == 1.0
    assert m["area"] == pytest.approx(4 * np.pi * 125, rel=0.01)


@pytest.fixture(scope="module")
def meshed(small_rec, tmp_path_factory):
    """``(capture, rec)``: a copy of ``small_rec`` after ``lumimvs mesh --depth 6 --evaluate``."""
    pytest.importorskip("pymeshlab")
    import shutil

    cap, rec = small_rec
    r = tmp_path_factory.mktemp("meshed") / "rec"
    shutil.copytree(rec, r)
    assert main(["mesh", str(r), "--depth", "6", "--evaluate", str(cap), "--tau", "2.5"]) == 0
    return cap, r


@pytest.mark.slow
def test_mesh_command(meshed, tmp_path, capsys):
    import shutil

    cap, r = meshed
    mesh = trimesh.load(r / "mesh.ply", force="mesh")
    assert len(mesh.faces) > 500
    m = json.loads((r / "mesh_metrics.json").read_text())
    # against the ground truth in the object frame (measured 95.9 / 89.6 % at 2.5 mm, about a pixel)
    assert m["accuracy"][0] > 0.7 and m["completeness"][0] > 0.7, m
    capsys.readouterr()
    assert main(["mesh", str(r), "--depth", "6"]) == 2
    assert "mesh.ply: exists" in capsys.readouterr().err
    r2 = tmp_path / "rec"
    shutil.copytree(r, r2)
    (r2 / "points.ply").unlink()
    assert main(["mesh", str(r2), "--depth", "6", "--overwrite"]) == 2
    assert "points.ply: no such file" in capsys.readouterr().err


@pytest.mark.slow
def test_evaluate_takes_a_mesh(meshed, tmp_path, capsys):
    cap, r = meshed
    by_mesh = json.loads((r / "mesh_metrics.json").read_text())
    out = tmp_path / "ev"
    capsys.readouterr()
    assert main(["evaluate", str(r / "mesh.ply"), "--gt", str(cap), "--tau", "2.5", "--out", str(out), "--json"]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    saved = json.loads((out / "mesh_metrics.json").read_text())
    for key in ("accuracy", "completeness", "fscore", "chamfer"):
        assert saved[key] == by_mesh[key], key      # the mesh's own metrics, not a point cloud's
    assert line["chamfer"] == by_mesh["chamfer"] and line["n_points"] == by_mesh["n_points"]
    assert not (out / "metrics.json").exists()
    # the cloud next to it is still evaluated as points
    assert main(["evaluate", str(r / "points.ply"), "--gt", str(cap), "--tau", "2.5", "--out", str(out)]) == 0
    assert (out / "metrics.json").exists()
    capsys.readouterr()
    assert main(["evaluate", str(r / "mesh.ply"), "--gt", str(cap), "--tau", "2.5", "--out", str(out)]) == 2
    assert "mesh_metrics.json: exists" in capsys.readouterr().err
