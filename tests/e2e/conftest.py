"""The pinned runs the end-to-end demo tests read (``pinned_runs.py``): made once per session."""

import json

import pytest
from pinned_runs import cpu_supported, run_pinned


@pytest.fixture(scope="session")
def _numba_cache_filled():
    if not cpu_supported():
        pytest.skip("the pinned runs need an x86-64 CPU with AVX2 and FMA")
    proc = run_pinned("warm")
    assert proc.returncode == 0, proc.stderr


@pytest.fixture(scope="session")
def tiny_demo(_numba_cache_filled, tmp_path_factory):
    """``(folder, the JSON of its last printed line)`` of the tiny demo, run in a pinned child process."""
    out = tmp_path_factory.mktemp("tiny-demo") / "demo"
    proc = run_pinned("demo", out)
    assert proc.returncode == 0, proc.stderr
    return out, json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="session")
def small_capture_pinned(_numba_cache_filled, tmp_path_factory):
    """The folder of the small capture, simulated in a pinned child process."""
    out = tmp_path_factory.mktemp("pinned-capture") / "capture"
    proc = run_pinned("capture", out)
    assert proc.returncode == 0, proc.stderr
    return out
