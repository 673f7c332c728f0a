"""Inference throughput of the feature network: features per second on 1 M measurement vectors.

Also the GFLOP/s it reaches (2 x multiply-adds of its fc layers) and, in the same run, the GFLOP/s
of a large fp32 matmul on the same device, the ceiling for an MLP. Target (issue 3): inference at
least 70 % of the matmul rate; the paper quotes 1.3 s per million features on a GPU.

Two implementations of the same function are timed in the same run, interleaved chunk by chunk
with the matmul (so a busy machine slows all three alike), the best of ``--repeats`` kept per chunk:

* ``plain``: ``FeatureNet.features_from_measurements`` (the training forward) in chunks of
  ``--plain-batch`` rows, as the feature transform ran it before the fast path;
* ``fast``: ``lumimvs.model.inference.FeatureInference`` (preallocated ``addmm``, in-place
  LeakyReLU, cache-sized chunks of ``--batch`` rows, folded input scale and view columns; with
  several threads, one chunk per thread at a time instead of every GEMM split across threads).

The headline figures (``features_per_s``, ``gflops``) are the fast path's.

    python benchmarks/transform_throughput.py [--quick] [--threads N] [--model default|random|DIR]
        [--device cpu|cuda] [--batch 1024] [--plain-batch 16384] [--repeats 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, print_table  # noqa: E402

from lumimvs.model import FeatureNet, NetworkConfig, load_model  # noqa: E402
from lumimvs.model.inference import DEFAULT_BATCH, FeatureInference  # noqa: E402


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
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    ap.add_argument("--model", default="default",
                    help="model folder, 'default' (the shipped model) or 'random' (untrained, paper widths)")
    ap.add_argument("--batch", type=int, default=DEFAULT_BATCH, help="rows per chunk of the fast path")
    ap.add_argument("--plain-batch", type=int, default=16384, help="rows per forward pass of the plain path")
    ap.add_argument("--repeats", type=int, default=2, help="timed passes per implementation (best kept)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    dev = torch.device(args.device)

    if args.model == "random":
        net = FeatureNet(NetworkConfig(n_leds=24576))
    else:
        net = load_model(args.model)
    net = net.to(dev).eval()
    cfg = net.config
    n = 2**17 if args.quick else 2**20
    g = torch.Generator().manual_seed(0)
    # measurements at the scale of real ones (a unit-norm pattern on a lumitexel of entries ~1/L)
    meas = (torch.rand(n, cfg.n_measurements, generator=g) / cfg.n_leds ** 0.5).to(dev)
    ms, mi = net.split_measurements(meas)
    theta = torch.rand(n, generator=g).to(dev) * 6.283
    view = torch.stack([theta.cos(), theta.sin()], -1)  # one view per vector: the general case
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    fast = FeatureInference(net, batch=args.batch)
    out = torch.empty(n, cfg.out_dim(), device=dev)

    def plain(sl):
        with torch.inference_mode():
            out[sl] = net.features_from_measurements(ms[sl], mi[sl], view[sl])
        sync()

    def fast_run(sl):
        fast.features_from_measurements(ms[sl], mi[sl], view[sl], out=out[sl])
        sync()

    a = torch.rand(4096, 4096, device=dev)
    b = torch.rand(4096, 4096, device=dev)

    def mm(sl):
        torch.mm(a, b)
        sync()

    impls = {"plain": plain, "fast": fast_run, "mm": mm}
    chunks = [slice(s, min(n, s + args.plain_batch)) for s in range(0, n, args.plain_batch)]
    for fn in impls.values():  # warm-up (first-call allocations, MKL's kernel selection)
        fn(chunks[0])
    # Interleaved at the grain of one chunk (about a second each): plain, fast and one matmul per
    # chunk, in rotating order. On a shared machine the load changes within seconds; timing each
    # implementation over a whole pass, one after the other, compared them under different loads
    # (a 1 s matmul caught a quiet moment, a 60 s inference pass did not). Per chunk the best of
    # --repeats is kept; the totals are sums over the chunks.
    times = {k: [float("inf")] * len(chunks) for k in impls}
    order = list(impls)
    for _ in range(args.repeats):
        for c, sl in enumerate(chunks):
            for name in order:
                t0 = time.perf_counter()
                impls[name](sl)
                times[name][c] = min(times[name][c], time.perf_counter() - t0)
            order = order[1:] + order[:1]
    best = {k: sum(v) for k, v in times.items()}
    mm_flops = 2 * 4096**3 * len(chunks)
    with torch.inference_mode():  # both implementations give the same features
        max_diff = (fast.features_from_measurements(ms[:4096], mi[:4096], view[:4096])
                    - net.features_from_measurements(ms[:4096], mi[:4096], view[:4096])).abs().max().item()

    flops = fc_flops(net)
    mm_gflops = mm_flops / best["mm"] / 1e9
    rate = {k: flops * n / best[k] / 1e9 for k in ("plain", "fast")}
    rows = [
        {"what": f"plain forward, batch {args.plain_batch}", "time (s)": f"{best['plain']:.2f}",
         "vectors/s": f"{n / best['plain']:,.0f}", "GFLOP/s": f"{rate['plain']:.1f}",
         "of matmul": f"{100 * rate['plain'] / mm_gflops:.0f} %"},
        {"what": f"fast path, batch {args.batch}", "time (s)": f"{best['fast']:.2f}",
         "vectors/s": f"{n / best['fast']:,.0f}", "GFLOP/s": f"{rate['fast']:.1f}",
         "of matmul": f"{100 * rate['fast'] / mm_gflops:.0f} %"},
        {"what": f"fp32 matmul 4096^3, x {len(chunks)}", "time (s)": f"{best['mm']:.2f}", "vectors/s": "", "GFLOP/s": f"{mm_gflops:.1f}",
         "of matmul": "100 %"},
    ]
    print(f"{n:,} measurement vectors on {dev}, {torch.get_num_threads()} threads, model {args.model}, "
          f"{flops / 1e6:.2f} MFLOP/vector, best of {args.repeats}")
    print_table(rows, ["what", "time (s)", "vectors/s", "GFLOP/s", "of matmul"])
    print(f"fast path: {100 * rate['fast'] / mm_gflops:.0f} % of the matmul rate (plain {100 * rate['plain'] / mm_gflops:.0f} %), "
          f"{best['plain'] / best['fast']:.2f}x the plain forward, {best['fast'] * 2**20 / n:.1f} s per million features "
          f"(paper, GPU: 1.3 s); max |fast - plain| = {max_diff:.1e}")
    finish("transform_throughput", {
        "features_per_s": n / best["fast"], "gflops": rate["fast"], "matmul_gflops": mm_gflops,
        "fraction_of_matmul": rate["fast"] / mm_gflops, "seconds_per_million": best["fast"] * 2**20 / n,
        "plain_features_per_s": n / best["plain"], "plain_gflops": rate["plain"],
        "plain_fraction_of_matmul": rate["plain"] / mm_gflops, "speedup": best["plain"] / best["fast"],
        "max_abs_diff": max_diff, "vectors": n, "batch": args.batch, "plain_batch": args.plain_batch,
        "repeats": args.repeats, "model": args.model, "threads": torch.get_num_threads(), "device": str(dev),
        "quick": args.quick,
    })


if __name__ == "__main__":
    main()
