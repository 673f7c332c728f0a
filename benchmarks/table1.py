"""The paper's Table 1 (``table:loss``): held-out L_main of branches and networks vs measurements.

Trains every configuration of the table at the same step budget and evaluates it on the fixed
held-out set (k = 25; uninformative features score k ln k = 80.5):

* intensity-sensitive branch alone with 3, 5, 6, 8, 10 measurements,
* intensity-insensitive branch alone with 3, 5,
* the two-branch network with 3 + 3, 3 + 5, 5 + 3 and 5 + 5 (sensitive + insensitive).

Codes are 16 long in every configuration (8 + 8 for the network). The paper trained 500 K steps;
here the budget is ``--steps`` per configuration (split 1:1:3 into the network's phases), so the
absolute numbers are higher: the table is for comparing configurations at equal budget, above
all the 3 + 5 / 5 + 3 split of the default model.

    python benchmarks/table1.py [--quick] [--steps 2000] [--preset lightstage-paper] [--out runs/table1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, print_table  # noqa: E402

from lumimvs.model.network import load_model  # noqa: E402
from lumimvs.rig import get_preset  # noqa: E402
from lumimvs.train.evaluate import evaluate_model  # noqa: E402
from lumimvs.train.trainer import TrainConfig, run, split_steps  # noqa: E402

PAPER = {  # table:loss of the paper (bandwidth = measurements)
    "S3": 56.43, "S6": 53.98, "S8": 53.31, "S10": 53.17, "S5": 53.89, "I3": 55.32, "I5": 53.72,
    "B3+3": 11.33, "B3+5": 10.33, "B5+5": 9.45,
}
CONFIGS = {
    "S3": dict(branch="sensitive", m_sensitive=3, m_insensitive=0, d_sensitive=16),
    "S5": dict(branch="sensitive", m_sensitive=5, m_insensitive=0, d_sensitive=16),
    "S6": dict(branch="sensitive", m_sensitive=6, m_insensitive=0, d_sensitive=16),
    "S8": dict(branch="sensitive", m_sensitive=8, m_insensitive=0, d_sensitive=16),
    "S10": dict(branch="sensitive", m_sensitive=10, m_insensitive=0, d_sensitive=16),
    "I3": dict(branch="insensitive", m_sensitive=0, m_insensitive=3, d_insensitive=16),
    "I5": dict(branch="insensitive", m_sensitive=0, m_insensitive=5, d_insensitive=16),
    "B3+3": dict(m_sensitive=3, m_insensitive=3),
    "B3+5": dict(m_sensitive=3, m_insensitive=5),
    "B5+3": dict(m_sensitive=5, m_insensitive=3),
    "B5+5": dict(m_sensitive=5, m_insensitive=5),
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="lightstage-lite, 150 steps, 3 configurations, 20 batches")
    ap.add_argument("--steps", type=int, default=2000, help="training steps per configuration")
    ap.add_argument("--preset", default="lightstage-paper")
    ap.add_argument("--batches", type=int, default=200, help="held-out batches per evaluation")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", type=Path, default=Path("runs/table1"), help="run folders (reruns resume/skip)")
    ap.add_argument("--only", default=None, help="comma-separated subset of configurations")
    args = ap.parse_args(argv)
    names = list(CONFIGS)
    preset, steps, batches = args.preset, args.steps, args.batches
    if args.quick:
        preset, steps, batches, names = "lightstage-lite", 150, 20, ["S3", "I5", "B3+5"]
    if args.only:
        names = args.only.split(",")
    rig = get_preset(preset)
    rows, results = [], {}
    for name in names:
        net_cfg = CONFIGS[name]
        branch = net_cfg.get("branch", "both")
        cfg = TrainConfig(rig=preset, network=net_cfg, eval_batches=batches, threads=args.threads,
                          checkpoint_every=max(500, steps // 4), **split_steps(steps, branch))
        run_dir = args.out / f"{preset}-{steps}" / name
        seconds = None  # a configuration finished by an earlier invocation has no time of this one
        if not (run_dir / "model" / "model.json").exists():
            t0 = time.perf_counter()
            run(cfg, run_dir, resume=(run_dir / "config.json").exists(), progress=False)
            seconds = time.perf_counter() - t0
        ev = evaluate_model(load_model(run_dir / "model", rig=rig), rig, n_batches=batches)
        results[name] = {"l_main": ev["l_main"], "stderr": ev["stderr"], "measurements": net_cfg["m_sensitive"] + net_cfg["m_insensitive"],
                         "paper": PAPER.get(name), "train_seconds": seconds}
        rows.append({"config": name, "measurements": results[name]["measurements"], "L_main": f"{ev['l_main']:.2f} +- {ev['stderr']:.2f}",
                     "paper (500K steps)": PAPER.get(name, "-"),
                     "train s": "earlier" if seconds is None else f"{seconds:.0f}"})
        print_table(rows, list(rows[0]))
    better = None
    if "B3+5" in results and "B5+3" in results:
        better = "3+5" if results["B3+5"]["l_main"] <= results["B5+3"]["l_main"] else "5+3"
        a, b = results["B3+5"], results["B5+3"]
        diff, se = abs(a["l_main"] - b["l_main"]), (a["stderr"] ** 2 + b["stderr"] ** 2) ** 0.5
        print(f"split: 3+5 {a['l_main']:.2f} vs 5+3 {b['l_main']:.2f} -> {better} is better by {diff:.2f} "
              f"({diff / se:.1f} standard errors of the difference)")
    finish("table1", {"preset": preset, "steps": steps, "batches": batches, "results": results, "better_split": better,
                      "quick": args.quick})


if __name__ == "__main__":
    main()
