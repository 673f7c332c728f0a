"""How often the matching cost alone puts the surface at the right depth, per reconstruction.

``lumimvs.evaluate.cost_sweep``: at a grid of ground-truth pixels, the PatchMatch cost of each
reconstruction's feature maps at the true plane moved by -6..6 mm in 0.25 mm steps; a hit is a
lowest cost within ``--tau`` of the truth; the median cost at the truth (high: the features differ
between views) and beyond ``--tau`` (close to it: the cost is flat along the ray). Next to it, the
reconstruction's own accuracy and completeness at ``--tau`` where ``lumimvs evaluate`` or
``benchmarks/quality.py`` left a ``metrics.json``. Numbers: docs/results.md, "The matching cost at the true surface".

    python benchmarks/cost_sweep.py --gt CAPTURE REC [REC ...] [--quick] [--set mean_sigma=0 ...]

Prints a table and writes ``benchmarks/results/cost_sweep.json``. The lowest-cost offsets are also a
field: each swept pixel's surface moved to where the cost alone puts it (``signed_field``). Its
median per band of normal elevation is printed next to the reconstruction's own signed error
(``lumimvs.evaluate.error_field``), with the correlation of the two smooth parts: what of the
reconstruction's bias is already in the cost at the true plane ("The bias is in the cost at the
true plane"). ``--set KEY=VALUE`` sweeps with a PatchMatch setting of one's own in place of the
reconstruction's.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, print_table  # noqa: E402

from lumimvs.errors import LumimvsError  # noqa: E402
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


def setting(text: str) -> tuple[str, float | int | str]:
    """``KEY=VALUE`` -> ``(KEY, number or string)``."""
    key, eq, value = text.partition("=")
    if not eq or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    for kind in (int, float):
        try:
            return key, kind(value)
        except ValueError:
            pass
    return key, value


def compare_fields(points, signed, rec: Path, g, radius: float) -> tuple[dict, dict]:
    """The sweep's field, and where ``REC/points.ply`` exists the reconstruction's measured signed
    error beside it: the correlation of their smooth parts at the true surface's samples, their stds,
    and each one's median per elevation band."""
    import numpy as np

    from lumimvs.evaluate.error_field import by_elevation, field_at, signed_errors
    from lumimvs.io.ply import read_points_ply

    step = max(1, len(g.surface) // 6000)
    at, at_n = g.surface[::step], g.surface_normals[::step]
    fields = {"swept": field_at(points, signed, at, radius)}
    if (rec / "points.ply").is_file():
        pts = read_points_ply(rec / "points.ply")[0]
        keep, s, _ = signed_errors(pts, g.surface, g.surface_normals, tree=g.surface_tree)
        fields["rec"] = field_at(pts[keep], s, at, radius)
    ok = np.all([np.isfinite(f) for f in fields.values()], 0)
    if ok.sum() < 3:
        return {}, {}
    summary = {}
    if "rec" in fields:
        swept, meas = fields["swept"][ok], fields["rec"][ok]
        summary = {"field corr.": round(float(np.corrcoef(meas, swept)[0, 1]), 3),
                   "field std swept / rec": f"{swept.std():.2f} / {meas.std():.2f}"}
    bands = {name: {f"{b['elevation_from']:.0f}..{b['elevation_to']:.0f}": round(b["median"], 2)
                    for b in by_elevation(f[ok], at_n[ok], 1.0, 20.0)} for name, f in fields.items()}
    return summary, bands


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recs", nargs="+", type=Path, help="Reconstruction folders (REC/features, REC/masks, REC/reconstruct.json).")
    ap.add_argument("--gt", type=Path, required=True, help="The simulated capture they reconstruct (its gt/views).")
    ap.add_argument("--tau", type=float, default=1.0, help="Hit distance (mm).")
    ap.add_argument("--threads", type=int, default=2, help="Torch threads.")
    ap.add_argument("--quick", action="store_true", help="Every 12th pixel of every 4th view (default: 6th of every 2nd).")
    ap.add_argument("--set", type=setting, action="append", default=[], metavar="KEY=VALUE",
                    help="A PatchMatch setting in place of the reconstruction's (repeatable).")
    ap.add_argument("--max-offset", type=float, default=6.0, help="Largest offset (mm) each way.")
    ap.add_argument("--offset-step", type=float, default=0.25, help="Step (mm) between offsets.")
    ap.add_argument("--radius", type=float, default=3.0, help="Radius (mm) of the fields' smooth parts.")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    from lumimvs.evaluate.against_gt import ground_truth

    cfg = CostSweepConfig(max_offset=args.max_offset, offset_step=args.offset_step, tau=args.tau,
                          stride=12 if args.quick else 6, view_step=4 if args.quick else 2)
    try:
        cfg.validate()
        g = ground_truth(args.gt)
    except LumimvsError as e:
        sys.exit(f"cost_sweep: {e}")
    rows, band_rows = [], []
    for rec in args.recs:
        t0 = time.perf_counter()
        try:
            out = run(rec, args.gt, cfg, patchmatch=dict(args.set))
            field, bands = compare_fields(out.pop("field_points"), out.pop("field_signed"), rec, g, args.radius)
        except LumimvsError as e:
            sys.exit(f"cost_sweep: {e}")
        band_rows += [{"rec": f"{rec} ({who})", **b} for who, b in bands.items()]
        rows.append({"rec": str(rec), "pixels": out["pixels"], "hit rate %": round(100 * out["hit_rate"], 2),
                     "chance %": round(100 * out["chance"], 2), "median |offset| mm": round(out["median_abs_offset"], 2),
                     "cost at truth": round(out["cost_at_truth"], 3), "cost elsewhere": round(out["cost_elsewhere"], 3),
                     **reconstruction_metrics(rec, args.tau), **field, "s": round(time.perf_counter() - t0, 1),
                     "per_view": out["per_view"]})
    print_table(rows, ["rec", "pixels", "hit rate %", "chance %", "median |offset| mm", "cost at truth", "cost elsewhere",
                       "accuracy", "completeness", "field corr.", "field std swept / rec", "s"])
    if band_rows:
        print("\nmedian signed error (mm, + outside) per band of normal elevation: the sweep's field and the reconstruction's")
        print_table(band_rows, list(dict.fromkeys(k for b in band_rows for k in b)))
    finish("cost_sweep", {"capture": str(args.gt), "settings": out["settings"], "patchmatch": dict(args.set),
                          "rows": rows, "bands": band_rows})


if __name__ == "__main__":
    main()
