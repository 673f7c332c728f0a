"""Seconds per reference view of the multi-channel PatchMatch (photometric + geometric pass) at
512 x 375 (the paper camera at 1/8) with C = 4 and the default settings (window radius 5, step 2),
and how the time grows with pixels, channels and source views (log-log exponents).

The scene is a textured sphere (r = 70 mm, 22 % of the frame) on the turntable, seen by 24 views.
``seconds_per_view`` is measured on whole views (0 and 12) with the object's mask, as the
pipeline runs them (pixels off the object carry no hypothesis); ``all_views_s`` is 24 times it.
The smaller rows time a block of pixels at the image centre (a reference mask), from which
``full_frame_seconds_per_view`` extrapolates a frame entirely covered by the object, and the
exponents. Target (issue 5): all 24 views in under 10 minutes on the 2-core machine.

    python benchmarks/mvs_speed.py [--quick] [--threads N] [--device cpu|cuda] [--backend auto|torch|numba] [--compare-torch]

The same code runs on CUDA (``--device cuda``); raise ``chunk_size`` there. On the CPU the cost
kernel is the fused numba kernel by default (``PatchMatchConfig.backend = "auto"``); the run also
times COLMAP's dense window (``window_step = 1``) and the other thread count, and with
``--compare-torch`` the torch backend (ratio numba / torch, CPU only). The numba kernel's threads
follow the torch threads (``--threads``).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _common import best_time, finish, print_table

from lumimvs.mvs import PatchMatchConfig, run_patchmatch
from lumimvs.rig import Turntable, get_preset


def scene(channels: int, device: str, scale: float = 0.125):
    rig = get_preset("lightstage-paper", scale=scale)
    cam = rig.camera
    tt = Turntable.uniform(24)
    cams = [cam.cam_from_world @ tt.world_from_object(i) for i in range(24)]
    rng = np.random.default_rng(0)
    k = rng.normal(size=(channels, 6, 3))
    k *= (2 * np.pi / rng.uniform(8, 25, (channels, 6, 1))) / np.linalg.norm(k, axis=-1, keepdims=True)
    ph = rng.uniform(0, 2 * np.pi, (channels, 6))
    c0, r0 = np.array([0.0, 0.0, 45.0]), 70.0
    K = cam.K
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    imgs, depths = [], []
    for T in cams:
        inv = np.linalg.inv(T)
        d = rays @ inv[:3, :3].T
        o = inv[:3, 3]
        oc = o - c0
        a, b, c = (d * d).sum(-1), 2 * d @ oc, oc @ oc - r0 * r0
        disc = b * b - 4 * a * c
        t = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0)
        X = o + t[..., None] * d
        img = 0.5 + 0.5 * np.sin(np.einsum("hwi,cti->hwct", X, k) + ph).mean(-1)
        img[disc <= 0] = 0
        imgs.append(torch.from_numpy(img.transpose(2, 0, 1).astype(np.float32)).to(device))
        depths.append(torch.from_numpy(t.astype(np.float32)).to(device))
    return K, cams, imgs, depths, (cam.height, cam.width)


def block_mask(shape, bh, bw, device):
    H, W = shape
    m = torch.zeros(shape, dtype=torch.bool, device=device)
    y0, x0 = (H - bh) // 2, (W - bw) // 2
    m[y0:y0 + bh, x0:x0 + bw] = True
    return m


def warm_up(K, cams, imgs, depths, shape, cfg, sources):
    """One tiny run, so that loading the numba kernels (compiled and cached on disk) is not timed."""
    time_view(K, cams, imgs, depths, block_mask(shape, 2, 2, imgs[0].device), cfg, sources)


def time_view(K, cams, imgs, depths, mask, cfg, sources, ref=0):
    masks = [torch.ones_like(mask)] * len(imgs)
    masks[ref] = mask

    def run():
        r = run_patchmatch(imgs, K, cams, ref, sources, cfg, masks, apply_filter=False)
        run_patchmatch(imgs, K, cams, ref, sources, cfg, masks, init=(r.depth, r.normal), source_depths=depths)
        if imgs[0].is_cuda:
            torch.cuda.synchronize()

    return best_time(run, 1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smaller pixel blocks (under a minute)")
    ap.add_argument("--threads", type=int, default=0,
                    help="torch (and numba) threads; 0: all cores. The other count (1, or 2) is timed too.")
    ap.add_argument("--compare-torch", action="store_true", help="also time the torch backend (slow)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--backend", default="auto", choices=["auto", "torch", "numba"],
                    help="PatchMatchConfig.backend of the table (auto: numba on the CPU, torch elsewhere)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    dev = args.device
    bh, bw = (16, 24) if args.quick else (32, 48)
    K, cams, imgs, depths, shape = scene(4, dev)
    H, W = shape
    cfg = PatchMatchConfig(backend=args.backend)
    from lumimvs.mvs import select_source_views

    S0 = cfg.num_source_views  # the default, as the pipeline runs
    src0 = select_source_views(cams, 0, S0)
    mask = block_mask(shape, bh, bw, dev)
    warm_up(K, cams, imgs, depths, shape, cfg, src0)
    # the headline: whole views of the object (its mask, as the pipeline runs them)
    full_views = [0] if args.quick else [0, 12]
    t_full = []
    for v in full_views:
        obj = depths[v] > 0
        t_full.append(time_view(K, cams, imgs, depths, obj, cfg, select_source_views(cams, v, S0), ref=v))
    per_view = float(np.mean(t_full))
    obj_px = int((depths[0] > 0).sum())
    rows = [{"what": f"C=4, {S0} sources, whole view {v} ({int((depths[v] > 0).sum())} object px)", "s": f"{tv:.2f}",
             "s / 1k px": f"{1000 * tv / int((depths[v] > 0).sum()):.2f}"} for v, tv in zip(full_views, t_full)]
    t = time_view(K, cams, imgs, depths, mask, cfg, src0)
    px = bh * bw
    frame_per_view = t * H * W / px
    rows.append({"what": f"C=4, {S0} sources, {px} px block", "s": f"{t:.2f}", "s / 1k px": f"{1000 * t / px:.2f}"})

    def exponent(xs, ts):
        return float(np.polyfit(np.log(xs), np.log(ts), 1)[0])

    # pixels
    t2 = time_view(K, cams, imgs, depths, block_mask(shape, 2 * bh, bw, dev), cfg, src0)
    e_px = exponent([px, 2 * px], [t, t2])
    rows.append({"what": f"C=4, {S0} sources, {2 * px} px block", "s": f"{t2:.2f}", "s / 1k px": f"{500 * t2 / px:.2f}"})
    # channels
    tc = {4: t}
    for C in (1, 8):
        Kc, cc, ic, dc, _ = scene(C, dev)
        tc[C] = time_view(Kc, cc, ic, dc, mask, cfg, src0)
        rows.append({"what": f"C={C}, {S0} sources, {px} px block", "s": f"{tc[C]:.2f}", "s / 1k px": f"{1000 * tc[C] / px:.2f}"})
    e_c = exponent(sorted(tc), [tc[c] for c in sorted(tc)])
    # sources
    ts = {4: t}
    for S in (2, 8):
        cs = PatchMatchConfig(num_source_views=S, top_k_views=min(2, S), backend=args.backend)
        ts[S] = time_view(K, cams, imgs, depths, mask, cs, select_source_views(cams, 0, S))
        rows.append({"what": f"C=4, {S} sources, {px} px block", "s": f"{ts[S]:.2f}", "s / 1k px": f"{1000 * ts[S] / px:.2f}"})
    e_s = exponent(sorted(ts), [ts[s] for s in sorted(ts)])
    # COLMAP's dense window (step 1) and the other thread count, same run
    cs1 = PatchMatchConfig(window_step=1, backend=args.backend)
    t_step1 = time_view(K, cams, imgs, depths, mask, cs1, src0)
    rows.append({"what": f"C=4, {S0} sources, window_step 1 (COLMAP), {px} px block", "s": f"{t_step1:.2f}",
                 "s / 1k px": f"{1000 * t_step1 / px:.2f}"})
    n_threads = torch.get_num_threads()
    other = 1 if n_threads > 1 else min(2, os.cpu_count() or 1)
    t_other = None
    if other != n_threads:
        torch.set_num_threads(other)
        t_other = time_view(K, cams, imgs, depths, mask, cfg, src0)
        torch.set_num_threads(n_threads)
        rows.append({"what": f"C=4, {S0} sources, {other} thread(s), {px} px block", "s": f"{t_other:.2f}",
                     "s / 1k px": f"{1000 * t_other / px:.2f}"})
    # backends: the first row with both (CPU), same run, same machine state
    comparison = None
    if dev == "cpu" and args.compare_torch:
        tb = {}
        for be in ("torch", "numba"):
            cb = PatchMatchConfig(backend=be)
            warm_up(K, cams, imgs, depths, shape, cb, src0)
            tb[be] = time_view(K, cams, imgs, depths, mask, cb, src0)
        comparison = {"torch_s": tb["torch"], "numba_s": tb["numba"], "ratio_numba_over_torch": tb["numba"] / tb["torch"],
                      "torch_seconds_per_view": tb["torch"] * H * W / px, "numba_seconds_per_view": tb["numba"] * H * W / px}
    backend = cfg.backend if cfg.backend != "auto" else ("numba" if dev == "cpu" else "torch")
    print(f"PatchMatch (photometric + geometric pass), default settings, {W} x {H}, device {dev}, "
          f"backend {backend}, torch (and numba) threads {torch.get_num_threads()}")
    print_table(rows, ["what", "s", "s / 1k px"])
    print_table([{"grows with": "pixels", "exponent": f"{e_px:.2f}"},
                 {"grows with": "channels (1, 4, 8)", "exponent": f"{e_c:.2f}"},
                 {"grows with": "source views (2, 4, 8)", "exponent": f"{e_s:.2f}"}], ["grows with", "exponent"])
    if comparison:
        print_table([{"backend": be, f"s ({px} px)": f"{comparison[be + '_s']:.2f}",
                      "s per view": f"{comparison[be + '_seconds_per_view']:.1f}"} for be in ("torch", "numba")],
                    ["backend", f"s ({px} px)", "s per view"])
        print(f"ratio numba / torch: {comparison['ratio_numba_over_torch']:.3f}")
    print(f"measured: {per_view:.1f} s per view of the object ({obj_px} of {H * W} px), {24 * per_view / 60:.1f} min for "
          f"24 views (target < 10 min); a frame full of object: {frame_per_view:.1f} s per view (extrapolated)")
    finish("mvs_speed", {
        "seconds_per_view": per_view, "views": 24, "width": W, "height": H, "channels": 4,
        "all_views_s": 24 * per_view, "object_pixels": obj_px, "full_views_timed": full_views,
        "full_frame_seconds_per_view": frame_per_view, "block_pixels": px, "block_seconds": t,
        "exponent_pixels": e_px, "exponent_channels": e_c, "exponent_sources": e_s,
        "device": dev, "quick": args.quick, "backend": backend, "backend_comparison": comparison,
        "threads": n_threads, "full_frame_seconds_per_view_window_step_1": t_step1 * H * W / px,
        "other_threads": other if t_other is not None else None,
        "full_frame_seconds_per_view_other_threads": None if t_other is None else t_other * H * W / px,
        "config": cfg.to_dict(),
    })


if __name__ == "__main__":
    main()
