"""Data-parallel training under torchrun: 2 single-threaded CPU ranks (gloo) on lightstage-lite.

One uninterrupted two-rank run is the reference: a two-rank run stopped inside the joint phase
and resumed ends with its weights and log; a resume with another world size is refused; the
ranks' gradients are averaged (weights of a one-process simulation, ``ddp_reference.py``); Ctrl-C stops every rank at
one step; and two ranks with k pairs each (effective batch 2k, twice the learning rate) reach a
held-out L_main no worse than one rank with k after the same number of samples, within the
measured seed spread (docs/results.md, "Data-parallel training"). About 160 s: marked slow.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lumimvs.model import load_model
from lumimvs.train.checkpoint import load_checkpoint
from lumimvs.train.distributed import rank_entropy, seeded_generators
from lumimvs.train.runs import ConfigMismatchError
from lumimvs.train.trainer import TrainConfig, run

slow = pytest.mark.slow

STEPS = 200  # the two-rank runs: 40 + 40 + 120 steps; the one-rank comparison: 400
#: The two-rank runs' learning rate: twice the one-rank run's 1e-3 (the linear scaling rule for twice the batch).
COMMON = ["--rig", "lightstage-lite", "--lr", "2e-3", "--threads", "1", "--device", "cpu", "--eval-batches", "100",
          "--log-every", "10", "--checkpoint-every", "1000", "--quiet"]
#: Largest excess (2 ranks - 1 rank) of the held-out L_main accepted: the paired difference measured
#: over seeds 0-3 at this budget is +1.2 +- 4.2 (std; seed 0, this test's: -4.8), each loss with a
#: stderr of ~0.4 over 100 batches (docs/results.md, "Data-parallel training").
MARGIN = 4.2
REFERENCE = Path(__file__).with_name("ddp_reference.py")


def torchrun(*args: str, ranks: int = 2) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(ranks),
           "-m", "lumimvs.train", *COMMON, *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    return r


def weights(run_dir):
    return torch.load(run_dir / "model" / "model.pt", weights_only=True)


def log(run_dir):
    return [(r["step"], r["phase"], r["loss"], r["l_main"]) for r in map(json.loads, (run_dir / "log.jsonl").read_text().splitlines())]


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp") / "run"
    torchrun("--out", str(out), "--steps", str(STEPS))
    return out


@slow
def test_the_run_records_the_job(two_ranks):
    doc = json.loads((two_ranks / "config.json").read_text())
    assert doc["distributed"] == {"world_size": 2, "backend": "gloo", "effective_batch": 50}
    card = load_model(two_ranks / "model").card
    assert card["distributed"] == doc["distributed"] and card["steps"]["total"] == STEPS
    ck = load_checkpoint(two_ranks / "checkpoints" / "last.pt")
    assert ck["world_size"] == 2 and ck["step"] == STEPS
    ranks = ck["rank_states"]  # every rank's own stream, rank 0's also at the top level
    assert ranks[0]["numpy_rng"] == ck["numpy_rng"] and ranks[1]["numpy_rng"] != ck["numpy_rng"]
    assert not torch.equal(ranks[0]["noise_rng"], ranks[1]["noise_rng"])
    assert [r[0] for r in log(two_ranks)] == list(range(10, STEPS + 1, 10))


@slow
def test_resume_is_exact(two_ranks, tmp_path):
    out = tmp_path / "run"
    torchrun("--out", str(out), "--steps", str(STEPS), "--stop-at", "130")  # inside the joint phase, with Adam state
    assert not (out / "model").exists() and load_checkpoint(out / "checkpoints" / "last.pt")["step"] == 130
    with pytest.raises(ConfigMismatchError, match="2 processes"):  # another world size: refused, nothing written
        run(TrainConfig.from_dict(json.loads((out / "config.json").read_text())["config"]), out, resume=True,
            progress=False)
    torchrun("--out", str(out), "--resume")
    a, b = weights(out), weights(two_ranks)
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert log(out) == log(two_ranks)


@slow
def test_two_ranks_of_k_learn_as_well_as_one_rank_of_k_per_sample(two_ranks, tmp_path):
    cfg = TrainConfig(rig="lightstage-lite", lr=1e-3, threads=1, device="cpu", eval_batches=100, log_every=50,
                      checkpoint_every=10_000, steps_sensitive=80, steps_insensitive=80, steps_joint=240)
    run(cfg, tmp_path / "one", progress=False)
    one = load_model(tmp_path / "one" / "model").card["heldout_loss"]
    two = load_model(two_ranks / "model").card["heldout_loss"]
    assert two["l_main"] < 60 and one["l_main"] < 60  # both learned (random features: ~78-80)
    assert two["l_main"] <= one["l_main"] + MARGIN, (two, one)


def simulated_ranks(tmp_path, steps: int, *ranks: int) -> dict[str, torch.Tensor]:
    """The weights of ``tests/train/ddp_reference.py`` (a fresh process: see its docstring)."""
    out = tmp_path / f"sim-{'-'.join(map(str, ranks))}.pt"
    r = subprocess.run([sys.executable, str(REFERENCE), str(out), str(steps), *map(str, ranks)], capture_output=True,
                       text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-4000:]
    return torch.load(out, weights_only=True)


@slow
def test_gradients_are_averaged_over_the_ranks(tmp_path):
    simulated_ranks(tmp_path, 1, 0)  # fills numba's cache, so that the ranks and the simulations below all read it
    out = tmp_path / "run"
    torchrun("--out", str(out), "--steps-sensitive", "0", "--steps-insensitive", "0", "--steps-joint", "2",
             "--eval-batches", "2")
    ddp = weights(out)

    def share_off(ref):  # Adam moves each weight by about +-lr per step: a wrong gradient flips many signs
        n_off = sum(int(((ddp[k] - ref[k]).abs() > 1e-5).sum()) for k in ddp)
        return n_off / sum(v.numel() for v in ddp.values())

    assert share_off(simulated_ranks(tmp_path, 2, 0, 1)) < 1e-3
    assert share_off(simulated_ranks(tmp_path, 2, 0)) > 0.1  # rank 0's gradient alone is another run


@slow
def test_ctrl_c_stops_every_rank_at_one_step_with_a_checkpoint(tmp_path):
    """torchrun forwards Ctrl-C (SIGINT) to its workers, which agree on the step to stop at."""
    import signal
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", "-m", "lumimvs.train",
           *COMMON, "--out", str(out), "--steps", "100000"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.monotonic() + 300
        while not ((out / "log.jsonl").is_file() and (out / "log.jsonl").read_text().count("\n") >= 2):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1][-3000:]
            time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "interrupted; checkpoint in" in err and err.count("interrupted;") == 1, err[-3000:]  # said once, by rank 0
    ck = load_checkpoint(out / "checkpoints" / "last.pt")
    assert ck["step"] >= 20 and ck["world_size"] == 2 and len(ck["rank_states"]) == 2
    assert not (out / "model").exists()


def test_rank_streams():
    assert rank_entropy(3, 0x7A1, 0) == [3, 0x7A1]  # rank 0 is the single-process run's stream
    a, b = (seeded_generators(3, 0x7A1, r)[0].uniform(size=4) for r in (0, 1))
    np.testing.assert_array_equal(a, np.random.default_rng([3, 0x7A1]).uniform(size=4))
    assert not np.allclose(a, b)
