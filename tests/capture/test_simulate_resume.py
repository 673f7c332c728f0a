"""Resuming and overwriting a simulated capture: the finished-marker is checked against the files,
and an overwrite with fewer views leaves none of the old ones behind."""

import pytest

from lumimvs.capture.format import check_capture, load_capture
from lumimvs.capture.simulate import SimulateConfig, run

LITE = dict(rig="lightstage-lite", scale=0.03, patterns=("fullon", "faces"))


def test_overwrite_with_fewer_views_removes_the_old_extra_views(tmp_path):
    out = run(SimulateConfig(views=4, **LITE), tmp_path / "cap", progress=False)
    assert (out / "views" / "03").is_dir() and (out / "gt" / "views" / "03").is_dir()
    run(SimulateConfig(views=2, **LITE), out, overwrite=True, progress=False)
    assert sorted(p.name for p in (out / "views").iterdir()) == ["00", "01"]
    assert sorted(p.name for p in (out / "gt" / "views").iterdir()) == ["00", "01"]
    assert load_capture(out).num_views == 2 and check_capture(out).ok


@pytest.mark.parametrize("damage", ["truncate", "delete", "delete-gt"])
def test_a_view_with_missing_or_truncated_files_is_redone(tmp_path, damage):
    out = run(SimulateConfig(views=3, **LITE), tmp_path / "cap", progress=False)
    photo = out / "views" / "01" / "face_+x.png"
    gt = out / "gt" / "views" / "01" / "depth.npy"
    want = photo.read_bytes(), gt.read_bytes()
    untouched = (out / "views" / "02" / "fullon.png").stat().st_mtime_ns
    if damage == "truncate":
        photo.write_bytes(want[0][: len(want[0]) // 2])
    elif damage == "delete":
        photo.unlink()
    else:
        gt.unlink()
    stats = {}
    run(SimulateConfig(views=3, **LITE), out, progress=False, stats=stats)
    assert stats["views_rendered"] == 1                             # only the damaged view
    assert (photo.read_bytes(), gt.read_bytes()) == want            # the same noise seed: the same bytes
    assert (out / "views" / "02" / "fullon.png").stat().st_mtime_ns == untouched
    assert check_capture(out).ok
