"""Light evaluations per second (points x LEDs / s) of the lumitexel renderers on the paper rig.

(a) eager PyTorch float32 (the same formula as tensors, ``render_lumitexels_torch``) and (b) the
fused numba kernel, measured in the same run on the same points. Target (issue 2): the fast path
>= 50 x eager and >= 400 M evaluations/s on a 2-core machine.

    python benchmarks/render_throughput.py [--quick] [--preset lightstage-paper]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import best_time, finish, print_table  # noqa: E402

from lumimvs.render import SurfacePoints, render_lumitexels, render_lumitexels_torch  # noqa: E402
from lumimvs.render.sampling import sample_points  # noqa: E402
from lumimvs.rig import get_preset  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer points and repeats (under a minute)")
    ap.add_argument("--preset", default="lightstage-paper")
    args = ap.parse_args(argv)

    rig = get_preset(args.preset)
    rng = np.random.default_rng(0)
    n_fast, n_eager, reps = (2000, 200, 3) if args.quick else (8000, 400, 5)
    pts = sample_points(rng, n_fast, rig)
    theta = rng.uniform(0, 2 * np.pi, n_fast)
    rgb = SurfacePoints(pts.position, pts.normal, pts.tangent, rng.uniform(0, 1, (n_fast, 3)), pts.rho_s,
                        pts.alpha_x, pts.alpha_y)
    sub = pts.take(np.arange(n_eager))
    out = np.empty((n_fast, 1, rig.n_leds), np.float32)
    render_lumitexels(pts.take(np.arange(4)), rig, theta[:4])  # JIT compile outside the timing
    render_lumitexels(rgb.take(np.arange(4)), rig, theta[:4])

    t_fast = best_time(lambda: render_lumitexels(pts, rig, theta, out=out), reps)
    t_rgb = best_time(lambda: render_lumitexels(rgb, rig, theta), max(1, reps - 2))
    t_eager = best_time(lambda: render_lumitexels_torch(sub, rig, theta[:n_eager]), reps)
    evals = lambda n, t: n * rig.n_leds / t  # noqa: E731
    fast, eager, fast_rgb = evals(n_fast, t_fast), evals(n_eager, t_eager), evals(n_fast, t_rgb)

    rows = [
        {"path": "eager PyTorch float32", "points": n_eager, "M evals/s": f"{eager / 1e6:.1f}", "x eager": "1.0"},
        {"path": "numba fused kernel (grey)", "points": n_fast, "M evals/s": f"{fast / 1e6:.1f}", "x eager": f"{fast / eager:.1f}"},
        {"path": "numba fused kernel (RGB, per channel)", "points": n_fast, "M evals/s": f"{fast_rgb / 1e6:.1f}",
         "x eager": f"{fast_rgb / eager:.1f}"},
    ]
    print(f"{rig.name}: {rig.n_leds} LEDs")
    print_table(rows, ["path", "points", "M evals/s", "x eager"])
    finish("render_throughput", {
        "leds": rig.n_leds, "fast_evals_per_s": fast, "eager_evals_per_s": eager, "fast_rgb_evals_per_s": fast_rgb,
        "speedup": fast / eager, "quick": args.quick,
    })


if __name__ == "__main__":
    main()
