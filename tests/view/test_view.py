"""``lumimvs view --save``: the recording holds every camera at its turntable pose, every fused
point with the error colours of ``lumimvs evaluate``, the per-view pictures and the mesh, as read
back by rerun's own reader; bad input is one line naming it, and nothing is written."""

import json
import shutil
import sys

import numpy as np
import pytest

pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from lumimvs.capture.format import load_capture  # noqa: E402
from lumimvs.cli import main  # noqa: E402
from lumimvs.io.ply import read_ply  # noqa: E402
from lumimvs.rig.turntable import rotation_z  # noqa: E402

pytestmark = pytest.mark.slow  # on the shared small reconstruction (small_rec), evaluated and meshed


def read_recording(path):
    """``{entity: [record batch, ...]}`` of the recording store, and the file's blueprint stores."""
    reader = RrdReader(path)
    out = {}
    for chunk in reader.stream():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out, reader.blueprints()


def column(batches, name):
    """Every row of column ``name`` over an entity's batches, as Python values."""
    return [row for b in batches if name in b.schema.names for row in b.column(name).to_pylist()]


def test_recording_of_a_reconstruction(view_rec, tmp_path, capsys):
    cap_dir, rec = view_rec
    out = tmp_path / "rec.rrd"
    assert main(["view", str(rec), "--save", str(out), "--tau", "1.5"]) == 0
    cap = load_capture(cap_dir)
    N = cap.num_views
    pts = read_ply(rec / "points.ply")
    assert f"{N} cameras, {len(pts)} points" in capsys.readouterr().out
    ents, blueprints = read_recording(out)
    assert len(blueprints) == 1  # the layout travels with the file

    cams = sorted(e for e in ents if e.startswith("/world/cameras/"))
    assert cams == [f"/world/cameras/{v:02d}" for v in range(N)]
    K = cap.rig.camera.K
    for v, e in enumerate(cams):
        (k,) = column(ents[e], "Pinhole:image_from_camera")
        np.testing.assert_allclose(np.array(k).reshape(3, 3).T, K, rtol=1e-6)  # rerun stores it column-major
        (t,) = column(ents[e], "Transform3D:translation")
        # the camera centre in the object frame: the rig's centre turned back by the view's angle
        np.testing.assert_allclose(np.reshape(t, 3), rotation_z(-cap.theta(v)) @ cap.rig.camera.center, atol=1e-3)

    (xyz,) = column(ents["/world/points"], "Points3D:positions")
    assert len(xyz) == len(pts)
    np.testing.assert_allclose(np.array(xyz), np.stack([pts["x"], pts["y"], pts["z"]], -1), atol=1e-4)
    # the colours are evaluate's errors.ply colours at the same tau (rgba packed as 0xRRGGBBAA)
    (rgba,) = column(ents["/world/points"], "Points3D:colors")
    err = read_ply(rec / "eval" / "errors.ply")
    got = np.array([[(c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255] for c in rgba])
    np.testing.assert_array_equal(got, np.stack([err["red"], err["green"], err["blue"]], -1))
    (e_mm,) = [c for b in ents["/world/points"] for n in b.schema.names if "error_mm" in n for c in b.column(n).to_pylist()]
    np.testing.assert_allclose(e_mm, err["error"], rtol=1e-5)

    # one photo, feature preview, depth and normal map per view on the view timeline
    for p in ("photo", "depth", "normal"):
        b = ents[f"/world/camera/{p}"]
        assert sorted(column(b, "view")) == list(range(N)), p
    assert sorted(column(ents["/world/camera"], "view")) == list(range(N))
    (mesh_v,) = column(ents["/world/mesh"], "Mesh3D:vertex_positions")
    assert len(mesh_v) == len(read_ply(rec / "mesh.ply"))
    ((text,),) = column(ents["/info"], "TextDocument:text")
    assert f"points: {len(pts)}" in text and "red >= 3 mm" in text


def test_depth_map_is_the_reconstructions(view_rec, tmp_path):
    from lumimvs.view.scene import load_scene

    _, rec = view_rec
    scene = load_scene(rec)
    np.testing.assert_array_equal(scene.views[2].depth, np.load(rec / "mvs" / "depth" / "02.npy"))
    # a surface facing the camera is blue (z towards the camera), none where there is no depth
    valid = scene.views[2].depth > 0
    assert np.median(scene.views[2].normal[valid][:, 2]) > 200 and not scene.views[2].normal[~valid].any()
    assert scene.views[2].features is not None and scene.views[2].features.shape == scene.views[2].photo.shape


def test_recording_of_a_capture(view_rec, tmp_path, capsys):
    cap_dir, _ = view_rec
    out = tmp_path / "cap.rrd"
    assert main(["view", str(cap_dir), "--save", str(out)]) == 0
    ents, _ = read_recording(out)
    N = load_capture(cap_dir).num_views
    assert len([e for e in ents if e.startswith("/world/cameras/")]) == N
    assert "/world/points" not in ents and "/world/camera/depth" not in ents
    assert sorted(column(ents["/world/camera/photo"], "view")) == list(range(N))
    (V,) = column(ents["/world/mesh"], "Mesh3D:vertex_positions")  # the simulated capture's ground truth
    import trimesh

    assert len(V) == len(trimesh.load(cap_dir / "gt" / "mesh.ply", force="mesh").vertices)


def test_overwrite_rule_and_atomic_write(view_rec, tmp_path, capsys, monkeypatch):
    _, rec = view_rec
    out = tmp_path / "v.rrd"
    out.write_bytes(b"old")
    assert main(["view", str(rec), "--save", str(out)]) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err and out.read_bytes() == b"old"
    # a failure while recording leaves the old file and no temporary one
    import lumimvs.view.record as record

    def boom(*a, **k):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(record, "log_scene", boom)
    with pytest.raises(RuntimeError):
        main(["view", str(rec), "--save", str(out), "--overwrite"])
    assert out.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["v.rrd"]
    monkeypatch.undo()
    assert main(["view", str(rec), "--save", str(out), "--overwrite"]) == 0
    assert out.read_bytes()[:4] == b"RRF2"  # rerun's file magic


@pytest.mark.parametrize("case,expect", [
    ("empty", "neither a reconstruction (no reconstruct.json) nor a capture (no capture.json)"),
    ("missing", "no such folder"),
    ("file", "not a folder"),
    ("demo", "a demo folder?"),
    ("suffix", "ends in .rrd"),
    ("moved", "is not found"),
    ("broken_map", "02.npy"),
])
def test_bad_input_is_one_line_naming_it(view_rec, tmp_path, capsys, case, expect):
    cap_dir, rec = view_rec
    src, out = tmp_path / "thing", tmp_path / "out.rrd"
    if case == "empty":
        src.mkdir()
    elif case == "file":
        src.write_text("x")
    elif case == "demo":
        src.mkdir()
        (src / "capture").mkdir()
        shutil.copy(cap_dir / "capture.json", src / "capture" / "capture.json")
    elif case == "suffix":
        src, out = rec, tmp_path / "out.html"
    elif case in ("moved", "broken_map"):
        shutil.copytree(rec, src)
        if case == "moved":
            d = json.loads((src / "reconstruct.json").read_text())
            d["capture"] = str(tmp_path / "gone")
            (src / "reconstruct.json").write_text(json.dumps(d))
        else:
            (src / "mvs" / "depth" / "02.npy").write_bytes(b"\x93NUMPY garbage")
    assert main(["view", str(src), "--save", str(out)]) == 2
    err = capsys.readouterr().err
    assert expect in err and err.count("\n") == 1, err
    assert str(src) in err or case == "suffix"
    assert not out.exists()


def test_without_rerun_says_how_to_install(view_rec, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun -> ImportError
    assert main(["view", str(view_rec[1]), "--save", str(tmp_path / "x.rrd")]) == 2
    assert "pip install 'lumimvs[view]'" in capsys.readouterr().err
