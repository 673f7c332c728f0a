"""How often the matching cost alone puts the surface at the right depth, per reconstruction.

``lumimvs.evaluate.cost_sweep``: at a grid of ground-truth pixels, the PatchMatch cost of each
reconstruction's feature maps at the true plane moved by -6..6 mm in 0.25 mm steps; a hit is a
lowest cost within ``--tau`` of the truth; the median cost at the truth (high: the features differ
between views) and beyond ``--tau`` (close to it: the cost is flat along the ray). Next to it, the
reconstruction's own accuracy and completeness at ``--tau`` where ``lumimvs evaluate`` or
``benchmarks/quality.py`` left a ``metrics.json``. Numbers: docs/results.md, "The matching cost at the true surface".

    python benchmarks/cost_sweep.py --gt CAPTURE REC [REC ...] [--quick]

Prints a table and writes ``benchmarks/results/cost_sweep.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, print_table  # noqa: E402

from lumimvs.evaluate.cost_sweep import CostSweepConfig, run  # noqa: E402


def reconstruction_metrics(rec: Path, tau: float) -> dict:
    """Accuracy and completeness (%) at ``tau`` from ``REC/metrics.json``, if it has that tau."""
    path = rec / "metrics.json"
    if not path.is_file():
        return {}
    m = json.loads(path.read_text())
    taus = m.get("tau") if isinstance(m.get("tau"), list) else [m.get("tau")]
    if tau not in taus:
        return {}
    i = taus.index(tau)
    pick = lambda key: m[key][i] if isinstance(m[key], list) else m[key]  # noqa: E731
    return {"accuracy": round(100 * pick("accuracy"), 1), "completeness": round(100 * pick("completeness"), 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recs", nargs="+", type=Path, help="Reconstruction folders (REC/features, REC/masks, REC/reconstruct.json).")
    ap.add_argument("--gt", type=Path, required=True, help="The simulated capture they reconstruct (its gt/views).")
    ap.add_argument("--tau", type=float, default=1.0, help="Hit distance (mm).")
    ap.add_argument("--threads", type=int, default=2, help="Torch threads.")
    ap.add_argument("--quick", action="store_true", help="Every 12th pixel of every 4th view (default: 6th of every 2nd).")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    cfg = CostSweepConfig(tau=args.tau, stride=12 if args.quick else 6, view_step=4 if args.quick else 2)
    rows = []
    for rec in args.recs:
        t0 = time.perf_counter()
        out = run(rec, args.gt, cfg)
        rows.append({"rec": str(rec), "pixels": out["pixels"], "hit rate %": round(100 * out["hit_rate"], 2),
                     "chance %": round(100 * out["chance"], 2), "median |offset| mm": out["median_abs_offset"],
                     "cost at truth": round(out["cost_at_truth"], 3), "cost elsewhere": round(out["cost_elsewhere"], 3),
                     **reconstruction_metrics(rec, args.tau), "s": round(time.perf_counter() - t0, 1),
                     "per_view": out["per_view"]})
    print_table(rows, ["rec", "pixels", "hit rate %", "chance %", "median |offset| mm", "cost at truth", "cost elsewhere", "accuracy", "completeness", "s"])
    finish("cost_sweep", {"capture": str(args.gt), "settings": out["settings"], "rows": rows})


if __name__ == "__main__":
    main()
