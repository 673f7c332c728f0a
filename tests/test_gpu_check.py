"""benchmarks/gpu_check.py: every section runs and records finite numbers (a dry run on the CPU here,
the real run where torch sees CUDA)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_check.py"
SECTIONS = ("render", "train", "features", "patchmatch_agreement", "patchmatch_speed")
HEADLINES = {
    "render": ("device_M_evals_per_s", "cpu_M_evals_per_s"),
    "train": ("device_steps_per_s_k25", "cpu_steps_per_s_k25"),
    "features": ("device_s_per_million_features", "cpu_s_per_million_features",
                 "device_s_per_million_pixels", "cpu_s_per_million_pixels"),
    "patchmatch_agreement": ("median_abs_depth_diff_mm", "share_within_0.1mm"),
}


def numbers(x):
    """Every number in a nested record (booleans excluded)."""
    if isinstance(x, dict):
        for v in x.values():
            yield from numbers(v)
    elif isinstance(x, list):
        for v in x:
            yield from numbers(v)
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        yield x


def run_check(tmp_path, *args, timeout):
    out = tmp_path / "gpu_check.json"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), *args], capture_output=True, text=True,
                          timeout=timeout)
    assert out.is_file(), proc.stdout[-2000:] + proc.stderr[-2000:]
    record = json.loads(out.read_text())
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == record  # the last line printed is the record
    return proc, record


def check_record(proc, record, device):
    assert record["complete"] and record["environment"]["device"].startswith(device)
    for name in SECTIONS:
        sec = record["sections"][name]
        assert sec.get("ok"), (name, sec.get("error"), sec.get("traceback"), proc.stderr[-2000:])
        res = sec["results"]
        assert all(math.isfinite(v) for v in numbers(res)), name
        for key in HEADLINES.get(name, ()):
            assert isinstance(res.get(key), (int, float)) and math.isfinite(res[key]), (name, key)
    assert any(k.startswith("device_s_per_view_") for k in record["sections"]["patchmatch_speed"]["results"])
    assert any(k.startswith("cpu_s_per_view_") for k in record["sections"]["patchmatch_speed"]["results"])
    render = record["sections"]["render"]["results"]
    assert render["agreement"]["pass"] and render["vs_float64_reference"]["pass"]
    assert record["sections"]["train"]["results"]["all_losses_finite"]
    assert proc.returncode == 0


@pytest.mark.slow
def test_gpu_check_dry_run_on_cpu(tmp_path):
    proc, record = run_check(tmp_path, "--device", "cpu", "--tiny", "--threads", "1", timeout=300)
    check_record(proc, record, "cpu")
    agree = record["sections"]["patchmatch_agreement"]["results"]
    # on the CPU the torch cost and the numba cost see the same random numbers: the same depths
    assert agree["share_within_0.1mm"] == 1.0
    assert agree["cost_device_vs_cpu"]["max_abs_cost_diff"] < 1e-4


@pytest.mark.slow
def test_gpu_check_section_failure_is_recorded(tmp_path):
    """--budget-s 0: nothing runs, every section says why, the record is still complete JSON."""
    proc, record = run_check(tmp_path, "--device", "cpu", "--tiny", "--budget-s", "0", "--sections", "render,train",
                             timeout=120)
    assert record["complete"] and set(record["sections"]) == {"render", "train"}
    assert all("budget" in s["skipped"] for s in record["sections"].values())
    assert proc.returncode == 1


@pytest.mark.gpu
@pytest.mark.slow
def test_gpu_check_on_cuda(tmp_path):
    proc, record = run_check(tmp_path, "--device", "cuda", "--quick", timeout=600)
    check_record(proc, record, "cuda")
    assert record["environment"]["device_name"]
