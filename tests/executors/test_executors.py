"""The executor interface without Ray: the serial executor's order and results, the option errors."""

import sys

import pytest

from lumimvs import executors
from lumimvs.cli import main
from lumimvs.errors import LumimvsError
from lumimvs.executors.serial import SerialExecutor


def record(log, x):
    log.append(x)
    return x * 10


def test_serial_runs_in_submission_order_when_gathered():
    log = []
    ex = SerialExecutor()
    a = ex.submit(record, log, 1)
    b = ex.submit(record, log, 2, after=[a])
    assert log == []  # nothing runs before gather
    assert ex.gather([b, a]) == [20, 10]
    assert log == [1, 2]


def test_serial_threads_hint_holds_while_tasks_run():
    import torch

    before = torch.get_num_threads()
    ex = SerialExecutor(threads=1)
    seen = ex.gather([ex.submit(torch.get_num_threads)], progress=False)
    assert seen == [1] and torch.get_num_threads() == before


def test_current_is_serial_outside_use():
    assert executors.current().name == "serial"
    ex = SerialExecutor()
    with executors.use(ex):
        assert executors.current() is ex
    assert executors.current() is not ex


def test_ray_missing_names_the_option(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(LumimvsError, match=r"--executor ray: Ray is not installed \(pip install 'lumimvs\[ray\]'\)"):
        executors.get_executor("ray")
    assert main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "rec"), "--executor", "ray"]) == 2
    assert "--executor ray" in capsys.readouterr().err


def test_address_errors_exit_2(tmp_path, capsys):
    assert main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "rec"), "--address", "127.0.0.1:1"]) == 2
    assert "--address: only with --executor ray" in capsys.readouterr().err
    pytest.importorskip("ray")
    import ray

    if ray.is_initialized():
        pytest.skip("a Ray session of another test is running")
    assert main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "rec"), "--executor", "ray",
                 "--address", "127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert "--address 127.0.0.1:1: no Ray cluster answers there" in err and "Traceback" not in err
    assert not ray.is_initialized() and not (tmp_path / "rec").exists()


def test_batch_refuses_two_captures_of_one_name(tmp_path, capsys):
    (tmp_path / "a" / "cap").mkdir(parents=True)
    (tmp_path / "b" / "cap").mkdir(parents=True)
    assert main(["batch", str(tmp_path / "a" / "cap"), str(tmp_path / "b" / "cap"), "--out", str(tmp_path / "out")]) == 2
    assert "same folder name" in capsys.readouterr().err
