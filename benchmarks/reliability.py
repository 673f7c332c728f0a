"""The bad-input catalogue and the loader fuzz of issue 17, outside pytest.

Runs every case of ``tests/reliability/cases.py`` (in-process, on small fixtures built in a
temporary folder) and 1,000 fuzzed documents per loader (``tests/reliability/fuzz.py``), prints a
table per class (cases, clear errors, tracebacks, silent acceptances, files changed), the failing
cases with whose fix they wait on, and as its last line the JSON written to
``benchmarks/results/reliability.json``::

    python benchmarks/reliability.py [--fuzz-examples 1000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "reliability"))

from cases import CASES, build_fixtures, describe, run_case, summary  # noqa: E402
from fuzz import LOADERS, fuzz  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fuzz-examples", type=int, default=1000, help="generated documents per loader")
    ap.add_argument("--keep", type=Path, default=None, help="build the fixtures and case folders here (kept)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "reliability.json")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep or Path(tmp)
        fixtures = build_fixtures(base / "fixtures")
        t_fix = time.perf_counter() - t0
        outcomes = [run_case(c, fixtures, base / "cases" / c.id) for c in CASES]
    t_cases = time.perf_counter() - t0 - t_fix

    by_cls = defaultdict(list)
    for o in outcomes:
        by_cls[o.case.cls].append(o)
    head = f"{'class':<24} {'cases':>5} {'clear':>6} {'tracebacks':>10} {'silent':>6} {'unclear':>7} {'files changed':>13}"
    print(head)
    print("-" * len(head))
    for cls in sorted(by_cls):
        s = summary(by_cls[cls])
        unclear = sum(o.kind == "unclear" for o in by_cls[cls])
        print(f"{cls:<24} {s['cases']:>5} {s['clear_errors']:>6} {s['tracebacks']:>10} {s['silent']:>6} {unclear:>7} "
              f"{s['files_changed']:>13}")
    total = summary(outcomes)
    print(f"{'all':<24} {total['cases']:>5} {total['clear_errors']:>6} {total['tracebacks']:>10} {total['silent']:>6} "
          f"{sum(o.kind == 'unclear' for o in outcomes):>7} {total['files_changed']:>13}")
    bad = [o for o in outcomes if not o.ok]
    if bad:
        print(f"\n{len(bad)} case(s) fail:")
        for o in bad:
            print(f"  {describe(o)}" + (f"\n    waits on: {o.case.owner}" if o.case.owner else ""))

    t1 = time.perf_counter()
    fuzz_cases, escapes = 0, {}
    print("\nfuzz (mutated documents; only LumimvsError may escape):")
    for name in LOADERS:
        r = fuzz(name, args.fuzz_examples)
        fuzz_cases += r["cases"]
        escapes.update({f"{name}: {k}": v for k, v in r["escapes"].items()})
        print(f"  {name:<8} {r['cases']:>5} documents, {r['lumimvs_errors']:>5} LumimvsError, {r['accepted']:>4} accepted, "
              f"{len(r['escapes'])} other exception type(s)")
        for k in r["escapes"]:
            print(f"      {k}")
    t_fuzz = time.perf_counter() - t1
    print(f"\ntime: fixtures {t_fix:.0f} s, cases {t_cases:.0f} s, fuzz {t_fuzz:.0f} s")

    result = {**total, "fuzz_cases": fuzz_cases, "fuzz_escapes": len(escapes)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    ok = total["tracebacks"] == total["silent"] == total["files_changed"] == 0 and not escapes and total["cases"] >= 60
    return 0 if ok and total["clear_errors"] == total["cases"] else 1


if __name__ == "__main__":
    sys.exit(main())
