"""Seconds for a 24-view virtual capture on the paper rig at 1/8 scale (512 x 375).

16 pattern photos (8 random learned-like patterns, pos + neg) + full-on + 6 face photos, shadows
on, 16-bit PNG with noise: the capture the demo and the quality benchmark use. Also the shading
throughput in light evaluations (surface samples x LEDs, RGB) per second of render time.
Target (issue 4): under 10 minutes on a 2-core machine.

    python benchmarks/simulate_speed.py [--quick] [--scene glossy-blob]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, print_table  # noqa: E402

from lumimvs.capture.simulate import SimulateConfig, run  # noqa: E402
from lumimvs.model import FeatureNet, NetworkConfig, save_model  # noqa: E402
from lumimvs.rig import get_preset  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2 views at 1/16 scale (under a minute)")
    ap.add_argument("--scene", default="glossy-blob")
    args = ap.parse_args(argv)
    views, scale = (2, 1 / 16) if args.quick else (24, 1 / 8)
    rig = get_preset("lightstage-paper")
    with tempfile.TemporaryDirectory() as tmp:
        torch.manual_seed(0)
        net = FeatureNet(NetworkConfig(n_leds=rig.n_leds))
        save_model(net, Path(tmp) / "model", {"rig_fingerprint": rig.fingerprint(), "rig_name": rig.name})
        cfg = SimulateConfig(scene=args.scene, rig="lightstage-paper", scale=scale, views=views,
                             patterns=("model", "fullon", "faces"), model=str(Path(tmp) / "model"))
        stats: dict = {}
        t0 = time.perf_counter()
        run(cfg, Path(tmp) / "capture", progress=True, stats=stats)
        seconds = time.perf_counter() - t0
    evals = stats["samples"] * stats["n_leds"] / stats["render_seconds"]
    rows = [{"scene": args.scene, "views": views, "size": f"{stats['width']}x{stats['height']}", "photos/view": stats["photos"],
             "samples/view": stats["samples"] // max(views, 1), "seconds": f"{seconds:.1f}",
             "s/view": f"{seconds / views:.1f}", "M evals/s": f"{evals / 1e6:.0f}"}]
    print_table(rows, list(rows[0]))
    finish("simulate_speed", {"seconds": seconds, "views": views, "width": stats["width"], "height": stats["height"],
                              "evals_per_s": evals, "photos_per_view": stats["photos"], "scene": args.scene,
                              "quick": args.quick})


if __name__ == "__main__":
    main()
