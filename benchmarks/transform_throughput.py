"""Inference throughput of the feature network: features per second on 1 M measurement vectors.

Also the GFLOP/s it reaches (2 x multiply-adds of its fc layers) and, in the same run, the GFLOP/s
of a large fp32 matmul on the same device, the ceiling for an MLP. Target (issue 3): inference at
least 70 % of the matmul rate; the paper quotes 1.3 s per million features on a GPU.

    python benchmarks/transform_throughput.py [--quick] [--device cpu|cuda] [--batch 16384]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from _common import best_time, finish, print_table  # noqa: E402

from lumimvs.model import FeatureNet, NetworkConfig  # noqa: E402


def fc_flops(net: torch.nn.Module) -> int:
    """FLOPs per input vector of all fc layers (2 per multiply-add), pattern layers excluded."""
    from lumimvs.model.patterns import PatternLayer

    skip = {id(m.weight) for m in net.modules() if isinstance(m, PatternLayer)}
    return sum(2 * m.in_features * m.out_features for m in net.modules()
               if isinstance(m, torch.nn.Linear) and id(m.weight) not in skip)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="131 K vectors instead of 1 M")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--batch", type=int, default=16384, help="vectors per forward pass")
    args = ap.parse_args(argv)
    dev = torch.device(args.device)

    cfg = NetworkConfig(n_leds=24576)
    net = FeatureNet(cfg).to(dev).eval()
    n = 2**17 if args.quick else 2**20
    ms = torch.rand(n, cfg.m_sensitive, device=dev)
    mi = torch.rand(n, cfg.m_insensitive, device=dev)
    theta = torch.rand(n, device=dev) * 6.283
    view = torch.stack([theta.cos(), theta.sin()], -1)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)

    def infer():
        with torch.inference_mode():
            for s in range(0, n, args.batch):
                sl = slice(s, s + args.batch)
                net.features_from_measurements(ms[sl], mi[sl], view[sl])
        sync()

    infer()  # warm-up
    t_inf = best_time(infer, 1 if not args.quick else 2)
    flops = fc_flops(net)
    gflops = flops * n / t_inf / 1e9

    a = torch.rand(4096, 4096, device=dev)
    b = torch.rand(4096, 4096, device=dev)

    def mm():
        torch.mm(a, b)
        sync()

    mm()
    t_mm = best_time(mm, 3)
    mm_gflops = 2 * 4096**3 / t_mm / 1e9
    rows = [
        {"what": f"feature net ({flops / 1e6:.2f} MFLOP/vector), batch {args.batch}", "time (s)": f"{t_inf:.2f}",
         "vectors/s": f"{n / t_inf:,.0f}", "GFLOP/s": f"{gflops:.1f}"},
        {"what": "fp32 matmul 4096^3", "time (s)": f"{t_mm:.3f}", "vectors/s": "", "GFLOP/s": f"{mm_gflops:.1f}"},
    ]
    print(f"{n:,} measurement vectors on {dev}, {torch.get_num_threads()} threads")
    print_table(rows, ["what", "time (s)", "vectors/s", "GFLOP/s"])
    print(f"inference reaches {100 * gflops / mm_gflops:.0f} % of the matmul rate; "
          f"{t_inf * 2**20 / n:.1f} s per million features (paper, GPU: 1.3 s)")
    finish("transform_throughput", {
        "features_per_s": n / t_inf, "gflops": gflops, "matmul_gflops": mm_gflops, "fraction_of_matmul": gflops / mm_gflops,
        "seconds_per_million": t_inf * 2**20 / n, "vectors": n, "batch": args.batch, "device": str(dev), "quick": args.quick,
    })


if __name__ == "__main__":
    main()
