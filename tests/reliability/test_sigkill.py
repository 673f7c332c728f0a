"""SIGKILL at a random moment during train / simulate / features / reconstruct: the rerun ends
with the same bytes as an uninterrupted run (issue 17). Tiny inputs, real subprocesses."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

LUMIMVS = [sys.executable, "-m", "lumimvs.cli"]
VOLATILE = ("time", "created", "trained", "seconds", "per_s", "date", "elapsed", "duration")
"""JSON keys that record when or how fast, not what: left out of the comparison."""

SMALL = ["--rig", "lightstage-lite", "--scale", "0.03", "--views", "6"]
COMMANDS = {
    "simulate": (["simulate", *SMALL, "--patterns", "fullon,faces", "--out", "{out}"], None),
    "train": (["train", "--rig", "lightstage-lite", "--steps", "30", "--checkpoint-every", "4", "--eval-batches", "2",
               "--threads", "1", "--quiet", "--out", "{out}"], None),
    "features": (["features", "{cap}", "--method", "fullon", "--out", "{out}"], "cap"),
    "reconstruct": (["reconstruct", "{cap}", "--method", "oracle", "--iterations", "1", "--no-geom", "--out", "{out}"], "cap"),
}


def _env():
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONHASHSEED="0")
    env.pop("NUMBA_THREADING_LAYER", None)
    return env


def _run(argv, timeout=300):
    return subprocess.run(LUMIMVS + argv, capture_output=True, text=True, env=_env(), timeout=timeout)


def _strip(x):
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if not any(w in k.lower() for w in VOLATILE)}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def _checkpoint_bytes(path: Path) -> bytes:
    """A training checkpoint's content without its save time, canonically serialised (dict keys sorted,
    tensors as dtype, shape and raw bytes): pickle's bytes also depend on which objects are shared."""
    import torch

    from lumimvs.train.trainer import load_checkpoint

    def canon(x) -> bytes:
        if isinstance(x, dict):
            return b"{" + b",".join(repr(k).encode() + b":" + canon(x[k]) for k in sorted(x, key=repr)) + b"}"
        if isinstance(x, (list, tuple)):
            return b"[" + b",".join(canon(v) for v in x) + b"]"
        if isinstance(x, torch.Tensor):
            t = x.detach().cpu().contiguous()
            return f"T{t.dtype}{tuple(t.shape)}".encode() + t.reshape(-1).view(torch.uint8).numpy().tobytes()
        return repr(x).encode()

    return canon({k: v for k, v in load_checkpoint(path).items() if k != "saved"})


def _digest(folder: Path) -> dict[str, str]:
    """Content of every file under ``folder``; JSON without its volatile keys; temporary files are an error."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if not p.is_file():
            continue
        rel = str(p.relative_to(folder))
        if p.suffix == ".json":
            blob = json.dumps(_strip(json.loads(p.read_text())), sort_keys=True).encode()
        elif p.suffix == ".jsonl":
            blob = json.dumps([_strip(json.loads(ln)) for ln in p.read_text().splitlines() if ln.strip()]).encode()
        elif p.suffix == ".pt" and p.parent.name == "checkpoints":  # a checkpoint records when it was saved
            blob = _checkpoint_bytes(p)
        else:
            blob = p.read_bytes()
        out[rel] = hashlib.sha256(blob).hexdigest()
    return out


@pytest.fixture(scope="module")
def sigkill_capture(tmp_path_factory):
    cap = tmp_path_factory.mktemp("sk") / "cap"
    r = _run(["simulate", *SMALL, "--patterns", "fullon,faces", "--out", str(cap)])
    assert r.returncode == 0, r.stderr
    return cap


def _argv(cmd, out, cap):
    argv, _ = COMMANDS[cmd]
    return [a.format(out=out, cap=cap) for a in argv]


@pytest.mark.slow
@pytest.mark.parametrize("cmd,seed", [("simulate", 0), ("train", 0), ("train", 1), ("features", 0), ("reconstruct", 1)])
def test_rerun_after_sigkill_is_identical(cmd, seed, sigkill_capture, tmp_path):
    ref = tmp_path / "ref"
    t0 = time.perf_counter()
    r = _run(_argv(cmd, ref, sigkill_capture))
    duration = time.perf_counter() - t0
    # the tiny reconstruction's fusion may find no points (exit 2, its maps written): the rerun must end the same
    ref_rc = r.returncode
    assert ref_rc == 0 or (cmd == "reconstruct" and ref_rc == 2 and "fusion produced no points" in r.stderr), r.stderr[-2000:]

    out = tmp_path / "out"
    argv = _argv(cmd, out, sigkill_capture)
    # after the ~2 s of imports, somewhere in the work
    at = float(np.random.default_rng(seed).uniform(0.45, 0.95)) * duration
    p = subprocess.Popen(LUMIMVS + argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env(),
                         start_new_session=True)
    try:
        p.wait(timeout=at)
        killed = False  # finished before the kill: the test still checks the result
    except subprocess.TimeoutExpired:
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        killed = True
    rerun = list(argv)
    if cmd == "train":
        rerun += ["--resume"] if (out / "checkpoints" / "last.pt").is_file() else (["--overwrite"] if out.exists() else [])
    r = _run(rerun)
    assert r.returncode == ref_rc, f"rerun after SIGKILL at {at:.1f} s (killed: {killed}) failed:\n{r.stderr[-2000:]}"
    want, got = _digest(ref), _digest(out)
    assert sorted(got) == sorted(want), f"files differ: {sorted(set(got) ^ set(want))}"
    diff = [k for k in want if want[k] != got[k]]
    assert not diff, f"after SIGKILL at {at:.1f} s of {duration:.1f} s the rerun differs in {diff}"
