"""The Ray executor on a local two-CPU cluster (one session for the module): the same bytes as the
serial executor, a failed task and its rerun, ``lumimvs batch``."""

import os
import shutil
import time

import pytest

ray = pytest.importorskip("ray")

from executor_helpers import PM_ARGS, outputs  # noqa: E402

from lumimvs.cli import main  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def cluster():
    import sys

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test file
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def slow_write(path, text):
    time.sleep(0.5)
    path.write_text(text)
    return os.getpid()


def read_back(path):
    return path.read_text(), os.getpid()


def test_tasks_run_on_workers_after_their_dependencies(tmp_path):
    from lumimvs.executors.ray_executor import RayExecutor

    ex = RayExecutor()
    a = ex.submit(slow_write, tmp_path / "a.txt", "from a")
    b = ex.submit(read_back, tmp_path / "a.txt", after=[a])
    pid_a, (text, pid_b) = ex.gather([a, b], progress=False)
    assert text == "from a" and os.getpid() not in (pid_a, pid_b)


def test_reconstruct_on_ray_is_byte_identical_to_serial(egg_captures, tmp_path):
    cap, ref = egg_captures[2]
    rec = tmp_path / "rec"
    assert main(["reconstruct", str(cap), "--out", str(rec), *PM_ARGS, "--executor", "ray"]) == 0
    got, want = outputs(rec), outputs(ref)
    assert len(want) > 50 and "points.ply" in want and "mvs/depth/00.npy" in want and "mvs/normal/11.npy" in want
    assert got == want


def test_failed_task_costs_its_view_and_a_rerun_ends_identical(egg_captures, tmp_path):
    cap, ref = egg_captures[2]
    rec = tmp_path / "rec"
    blocker = rec / "mvs" / "photometric" / "normal" / "03.npy"
    blocker.mkdir(parents=True)  # the photometric task of view 3 cannot write its normal map
    with pytest.raises(IsADirectoryError):
        main(["reconstruct", str(cap), "--out", str(rec), *PM_ARGS, "--executor", "ray"])
    photo = sorted(p.name for p in (rec / "mvs" / "photometric" / "normal").glob("*.npy") if p.is_file())
    assert photo == [f"{v:02d}.npy" for v in range(12) if v != 3]  # every other view finished
    geo = {p.name for p in (rec / "mvs" / "depth").glob("*.npy")}
    assert geo and "03.npy" not in geo and not (rec / "points.ply").exists()  # views not needing 3 finished too
    kept = {n: (rec / "mvs" / "photometric" / "depth" / n).stat().st_mtime_ns for n in photo}
    shutil.rmtree(blocker)
    assert main(["reconstruct", str(cap), "--out", str(rec), *PM_ARGS, "--executor", "ray"]) == 0
    assert outputs(rec) == outputs(ref)
    assert {n: (rec / "mvs" / "photometric" / "depth" / n).stat().st_mtime_ns for n in photo} == kept  # resumed


def test_batch_gives_each_capture_its_serial_result(egg_captures, tmp_path):
    root = tmp_path / "batch"
    assert main(["batch", *[str(c) for c, _ in egg_captures], "--out", str(root), *PM_ARGS, "--executor", "ray"]) == 0
    for cap, ref in egg_captures:
        assert outputs(root / cap.name) == outputs(ref), cap.name
