"""The Ray executor on a local two-CPU cluster (one session for the module): the same bytes as the
serial executor, a failed task and its rerun, ``lumimvs batch``; the learned features' per-view
tasks likewise."""

import os
import shutil
import time

import pytest

ray = pytest.importorskip("ray")

from executor_helpers import PM_ARGS, outputs  # noqa: E402

from lumimvs.cli import main  # noqa: E402
from lumimvs.features.transform import feature_view  # noqa: E402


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


@pytest.mark.slow
def test_reconstruct_on_ray_is_byte_identical_to_serial(egg_captures, tmp_path):
    cap, ref = egg_captures[0]  # 8 views: the smallest is enough
    rec = tmp_path / "rec"
    assert main(["reconstruct", str(cap), "--out", str(rec), *PM_ARGS, "--executor", "ray"]) == 0
    got, want = outputs(rec), outputs(ref)
    assert len(want) > 30 and "points.ply" in want and "mvs/depth/00.npy" in want and "mvs/normal/07.npy" in want
    assert got == want


@pytest.mark.slow
def test_failed_task_costs_its_view_and_a_rerun_ends_identical(egg_captures, tmp_path):
    cap, ref = egg_captures[0]
    rec = tmp_path / "rec"
    blocker = rec / "mvs" / "photometric" / "normal" / "03.npy"
    blocker.mkdir(parents=True)  # the photometric task of view 3 cannot write its normal map
    with pytest.raises(IsADirectoryError):
        main(["reconstruct", str(cap), "--out", str(rec), *PM_ARGS, "--executor", "ray"])
    photo = sorted(p.name for p in (rec / "mvs" / "photometric" / "normal").glob("*.npy") if p.is_file())
    assert photo == [f"{v:02d}.npy" for v in range(8) if v != 3]  # every other view finished
    geo = {p.name for p in (rec / "mvs" / "depth").glob("*.npy")}
    assert geo and "03.npy" not in geo and not (rec / "points.ply").exists()  # views not needing 3 finished too
    kept = {n: (rec / "mvs" / "photometric" / "depth" / n).stat().st_mtime_ns for n in photo}
    shutil.rmtree(blocker)
    assert main(["reconstruct", str(cap), "--out", str(rec), *PM_ARGS, "--executor", "ray"]) == 0
    assert outputs(rec) == outputs(ref)
    assert {n: (rec / "mvs" / "photometric" / "depth" / n).stat().st_mtime_ns for n in photo} == kept  # resumed


@pytest.mark.slow
def test_batch_gives_each_capture_its_serial_result(egg_captures, tmp_path):
    root = tmp_path / "batch"
    assert main(["batch", *[str(c) for c, _ in egg_captures], "--out", str(root), *PM_ARGS, "--executor", "ray"]) == 0
    for cap, ref in egg_captures:
        assert outputs(root / cap.name) == outputs(ref), cap.name


@pytest.fixture(scope="module")
def learned_capture(tmp_path_factory):
    """A 4-view capture photographed with a (random) model's patterns, and the model."""
    import torch

    from lumimvs.capture.simulate import SimulateConfig
    from lumimvs.capture.simulate import run as simulate
    from lumimvs.model import FeatureNet, NetworkConfig, save_model
    from lumimvs.rig import get_preset

    root = tmp_path_factory.mktemp("learned")
    rig = get_preset("lightstage-lite")
    torch.manual_seed(0)
    save_model(FeatureNet(NetworkConfig(n_leds=rig.n_leds)), root / "model", {"rig_fingerprint": rig.fingerprint()})
    cap = simulate(SimulateConfig(scene="painted-egg", rig="lightstage-lite", scale=0.03, views=4, patterns=("model",),
                                  model=str(root / "model"), supersample=1, shadows=False, noise=False),
                   root / "cap", progress=False)
    return cap, root / "model"


def _features(rec):
    return {str(p.relative_to(rec)): p.read_bytes() for p in sorted(rec.rglob("*")) if p.is_file()}


def _fail_view_2(*args):
    if args[3] == 2:
        raise OSError("view 2 lost")
    return feature_view(*args)


@pytest.mark.slow
@pytest.mark.parametrize("noise", [0.0, 0.05])  # 0.05: the views' tasks chained through the noise generator
def test_learned_features_on_ray_are_byte_identical_to_serial(learned_capture, tmp_path, noise):
    from lumimvs.executors.ray_executor import RayExecutor
    from lumimvs.executors.serial import SerialExecutor
    from lumimvs.features.transform import FeatureConfig, run

    cap, model = learned_capture
    cfg = FeatureConfig(model=str(model), measurement_noise=noise)
    run(cfg, cap, tmp_path / "serial", progress=False, executor=SerialExecutor())
    run(cfg, cap, tmp_path / "ray", progress=False, executor=RayExecutor())
    want = _features(tmp_path / "serial")
    assert "features/03.npy" in want and "features/pca.json" in want and "masks/03.png" in want
    assert _features(tmp_path / "ray") == want and not (tmp_path / "ray" / "features" / "partial").exists()


@pytest.mark.slow
def test_learned_features_failed_view_on_ray_and_rerun_end_identical(learned_capture, tmp_path, monkeypatch):
    import lumimvs.features.transform as transform
    from lumimvs.executors.ray_executor import RayExecutor
    from lumimvs.features.transform import FeatureConfig, run

    cap, model = learned_capture
    cfg = FeatureConfig(model=str(model))
    run(cfg, cap, tmp_path / "serial", progress=False)
    rec = tmp_path / "rec"
    monkeypatch.setattr(transform, "feature_view", _fail_view_2)
    with pytest.raises(OSError, match="view 2 lost"):
        run(cfg, cap, rec, progress=False, executor=RayExecutor())
    partial = rec / "features" / "partial"
    assert sorted(p.name for p in partial.glob("*.npz")) == ["00.npz", "01.npz", "03.npz"]  # the others finished
    kept = {p.name: p.stat().st_mtime_ns for p in partial.glob("*.npz")}
    monkeypatch.undo()
    calls = []  # the rerun (serial here, so that the views it runs can be counted) keeps the finished views
    monkeypatch.setattr(transform, "feature_view", lambda *a: calls.append(a[3]) or feature_view(*a))
    run(cfg, cap, rec, progress=False)
    assert calls == [2] and len(kept) == 3
    assert _features(rec) == _features(tmp_path / "serial")
