"""Data-parallel training, measured: one rank with k pairs per step against two ranks with k each
(effective batch 2k) after the same number of samples (the two-rank run takes half the steps).

Runs ``lumimvs train`` (one process) and ``torchrun --nproc-per-node 2 -m lumimvs.train`` (gloo)
on ``lightstage-lite`` for each seed, single-threaded ranks, and reads the held-out L_main from
each model card. The last line is JSON: per seed both losses, their difference (2 ranks - 1 rank),
its mean and spread, and the wall time of each run.

    python benchmarks/ddp_compare.py [--steps 400] [--seeds 0,1,2] [--lr 1e-3] [--two-rank-lr 2e-3] [--out DIR]

``--two-rank-lr`` gives the two-rank run its own learning rate (the linear scaling rule: 2 x);
with ``--out`` a run whose model card exists is read, not trained again.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def train(out: Path, ranks: int, steps: int, seed: int, lr: float, k: int, eval_batches: int) -> dict:
    args = ["--rig", "lightstage-lite", "--out", str(out), "--steps", str(steps), "--k", str(k), "--lr", str(lr),
            "--seed", str(seed), "--threads", "1", "--device", "cpu", "--eval-batches", str(eval_batches),
            "--checkpoint-every", "100000", "--log-every", "50", "--quiet", "--overwrite"]
    cmd = ([sys.executable, "-m", "lumimvs.cli", "train", *args] if ranks == 1 else
           [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", str(ranks), "-m", "lumimvs.train", *args])
    t0 = time.perf_counter()
    if not (out / "model" / "model.json").is_file():
        subprocess.run(cmd, check=True, capture_output=True)
    card = json.loads((out / "model" / "model.json").read_text())
    return {"l_main": card["heldout_loss"]["l_main"], "stderr": card["heldout_loss"]["stderr"],
            "steps": card["steps"]["total"], "effective_batch": card["distributed"]["effective_batch"],
            "wall_s": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=400, help="Steps of the one-rank run (the two-rank run: half).")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--two-rank-lr", type=float, default=None, help="Learning rate of the two-rank run (default --lr).")
    ap.add_argument("--k", type=int, default=25)
    ap.add_argument("--eval-batches", type=int, default=200)
    ap.add_argument("--out", type=Path, default=None, help="Folder for the runs (default: a temporary one).")
    a = ap.parse_args()
    root = a.out or Path(tempfile.mkdtemp(prefix="ddp_compare_"))
    rows = []
    for seed in (int(s) for s in a.seeds.split(",")):
        lr2 = a.two_rank_lr or a.lr
        one = train(root / f"one_{seed}_lr{a.lr:g}", 1, a.steps, seed, a.lr, a.k, a.eval_batches)
        two = train(root / f"two_{seed}_lr{lr2:g}", 2, a.steps // 2, seed, lr2, a.k, a.eval_batches)
        rows.append({"seed": seed, "one_rank": one, "two_ranks": two, "diff": two["l_main"] - one["l_main"]})
        print(f"seed {seed}: 1 rank x {one['steps']} steps {one['l_main']:.2f} +- {one['stderr']:.2f} ({one['wall_s']:.0f} s); "
              f"2 ranks x {two['steps']} steps {two['l_main']:.2f} +- {two['stderr']:.2f} ({two['wall_s']:.0f} s)", flush=True)
    diffs = [r["diff"] for r in rows]
    print(json.dumps({"steps_one_rank": a.steps, "k": a.k, "lr": a.lr, "two_rank_lr": a.two_rank_lr or a.lr, "rows": rows, "diff_mean": statistics.mean(diffs),
                      "diff_std": statistics.stdev(diffs) if len(diffs) > 1 else None}))


if __name__ == "__main__":
    main()
