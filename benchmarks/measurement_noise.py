"""The pixel noise that ``--measurement-blur auto`` reads, for any number of captures.

Per capture: ``lumimvs.features.smoothing.relative_noise`` of the rebuilt ``model`` measurements in
views 0 and V/2 (the views ``auto`` reads), their median, and what ``auto`` would choose. Use it to
see where a capture of your own rig stands against the threshold. Numbers: docs/results.md,
"24 views, and smoothing when the photos are noisy".

    python benchmarks/measurement_noise.py CAPTURE [CAPTURE ...]

Prints a table and writes ``benchmarks/results/measurement_noise.json``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish  # noqa: E402

from lumimvs.capture.format import load_capture  # noqa: E402
from lumimvs.features.smoothing import auto_blur  # noqa: E402
from lumimvs.features.transform import view_mask  # noqa: E402


def measure(root: Path) -> dict:
    cap = load_capture(root)
    views = sorted({0, cap.num_views // 2})
    found = auto_blur([(cap.measurements(v, "model"), view_mask(cap, v)) for v in views])
    return {"capture": str(root), "views": views, **found}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("captures", nargs="+", type=Path)
    args = ap.parse_args()
    rows = [measure(c) for c in args.captures]
    print("| capture | noise per view | median | auto |\n|---|---|---|---|")
    for r in rows:
        per = " / ".join(f"{x * 100:.2f} %" for x in r["per_view"])
        print(f"| {r['capture']} | {per} | {r['noise'] * 100:.2f} % | {r['sigma']:g} px |")
    finish("measurement_noise", {"captures": rows})


if __name__ == "__main__":
    main()
