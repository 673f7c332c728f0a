"""Per-view PatchMatch throughput of the Ray executor against the serial one, the task overhead,
and a projection to N machines.

    python benchmarks/scale_out.py [--views 8] [--scale 0.05] [--out benchmarks/results/scale_out.json]

One capture (the painted egg in the lite rig, full-on photos: ordinary stereo matches it) is
simulated and its features computed once; the PatchMatch stage (photometric + geometric pass per
view, default options) then runs three times on copies of that folder: serial with 1 thread, serial
with 2 threads, Ray with 2 single-threaded workers (``ray.init(num_cpus=2)``, workers warmed up
first). All three must write the same bytes. The task overhead is the wall time per task of a chain
of trivial dependent Ray tasks. The projection takes the measured single-threaded cost per pass,
scales it by the pixel count to 4096 x 3000, and schedules the 24-view dependency structure
(photometric passes independent; a view's geometric pass after the photometric passes of it and its
sources) on N workers. Prints a table; the last line is JSON.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import torch


def noop(*_):
    return None


def warm(_):
    import lumimvs.pipeline  # noqa: F401 (the import a PatchMatch task pays once per worker)

    time.sleep(1.0)
    return os.getpid()


def digest(d: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(d.rglob("*.npy")):
        h.update(str(p.relative_to(d)).encode() + p.read_bytes())
    return h.hexdigest()[:16]


def pass_stage(rec: Path, cap, ex, pm) -> float:
    from lumimvs.mvs.geometry import cams_from_object
    from lumimvs.pipeline import features_identity, load_feature_maps, patchmatch_views

    images, masks = load_feature_maps(rec, cap.num_views, "cpu")
    t = time.perf_counter()
    patchmatch_views(images, masks, cap.rig.camera.K, cams_from_object(cap), pm, rec, progress=False,
                     made_from=features_identity(rec), executor=ex)
    return time.perf_counter() - t


def makespan(views: int, workers: int, sources: dict, cost: float, overhead: float) -> float:
    """List-scheduled finish time of the 2 x ``views`` passes on ``workers`` (each ``cost + overhead``)."""
    free = [0.0] * workers
    done = {}
    for v in range(views):  # photometric passes, in view order
        i = min(range(workers), key=free.__getitem__)
        free[i] += cost + overhead
        done[v] = free[i]
    for v in range(views):  # geometric pass after the photometric passes of v and its sources
        i = min(range(workers), key=free.__getitem__)
        free[i] = max(free[i], max(done[s] for s in [v, *sources[v]])) + cost + overhead
    return max(free)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--scale", type=float, default=0.05)
    ap.add_argument("--out", default="benchmarks/results/scale_out.json")
    args = ap.parse_args()

    import ray

    from lumimvs.capture.format import load_capture
    from lumimvs.capture.simulate import SimulateConfig
    from lumimvs.capture.simulate import run as simulate
    from lumimvs.executors.ray_executor import RayExecutor
    from lumimvs.executors.serial import SerialExecutor
    from lumimvs.features.transform import FeatureConfig
    from lumimvs.features.transform import run as run_features
    from lumimvs.mvs.geometry import cams_from_object, select_source_views
    from lumimvs.mvs.patchmatch import PatchMatchConfig
    from lumimvs.pipeline import resolve_patchmatch, with_working_volume

    tmp = Path(tempfile.mkdtemp(prefix="scale_out_"))
    try:
        cap_dir, base = tmp / "cap", tmp / "base"
        simulate(SimulateConfig(scene="painted-egg", rig="lightstage-lite", scale=args.scale, views=args.views,
                                patterns=("fullon",), supersample=1, shadows=False, noise=False), cap_dir, progress=False)
        run_features(FeatureConfig(method="fullon"), cap_dir, base, progress=False)
        cap = load_capture(cap_dir)
        pm = with_working_volume(resolve_patchmatch(PatchMatchConfig(), "fullon"), cap.rig)
        H, W = cap.rig.camera.height, cap.rig.camera.width
        cam0 = cams_from_object(cap)[0]
        passes = 2 * args.views
        runs, digests = {}, {}
        for name, threads in (("serial, 1 thread", 1), ("serial, 2 threads", 2)):
            rec = tmp / name.replace(", ", "_").replace(" ", "")
            shutil.copytree(base, rec)
            torch.set_num_threads(threads)
            runs[name] = pass_stage(rec, cap, SerialExecutor(), pm)
            digests[name] = digest(rec / "mvs")
        t0 = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
        ex = RayExecutor(threads=1)
        ex.gather([ex.submit(warm, i) for i in range(2)], progress=False)
        startup = time.perf_counter() - t0
        rec = tmp / "ray"
        shutil.copytree(base, rec)
        runs["ray, 2 workers x 1 thread"] = pass_stage(rec, cap, ex, pm)
        digests["ray, 2 workers x 1 thread"] = digest(rec / "mvs")
        n = 40  # a chain of dependent trivial tasks: submit + schedule + run + result, one after another
        t = time.perf_counter()
        prev = []
        for _ in range(n):
            prev = [ex.submit(noop, after=prev)]
        ex.gather(prev, progress=False)
        overhead = (time.perf_counter() - t) / n
        ray.shutdown()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    serial1, serial2, ray2 = runs["serial, 1 thread"], runs["serial, 2 threads"], runs["ray, 2 workers x 1 thread"]
    identical = len(set(digests.values())) == 1
    cost = serial1 / passes  # single-threaded seconds per pass at H x W
    factor = (4096 * 3000) / (H * W)
    # 24 turntable views: view 0's camera with the object turned by 15 degree steps about the axis (+z)
    import numpy as np

    def turned(i):
        a = -2 * np.pi * i / 24
        Rz = np.eye(4)
        Rz[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        return cam0 @ Rz

    cams = [turned(i) for i in range(24)]
    sources = {v: select_source_views(cams, v, pm.num_source_views, pm.min_triangulation_angle) for v in range(24)}
    full_cost = cost * factor
    proj = {w: makespan(24, w, sources, full_cost, overhead) for w in (1, 8, 64)}

    print(f"capture: painted egg, {args.views} views of {W} x {H}, PatchMatch defaults ({passes} passes); "
          f"load: {os.getloadavg()[0]:.1f} (1 min) on {os.cpu_count()} cores")
    print(f"{'executor':<28} {'s (PatchMatch)':>15} {'s / pass':>9} {'x serial 1t':>12}")
    for name, s in runs.items():
        print(f"{name:<28} {s:>15.1f} {s / passes:>9.2f} {serial1 / s:>12.2f}")
    print(f"outputs identical: {identical}; Ray start + worker warm-up: {startup:.1f} s (once per session); "
          f"task overhead: {overhead * 1000:.0f} ms per task")
    print(f"projection, 24 views at 4096 x 3000 (x{factor:.0f} pixels, {full_cost:.0f} s per pass single-threaded):")
    for w, s in proj.items():
        print(f"  {w:>3} workers: {s / 60:7.1f} min  (PatchMatch only; features and fusion once on one machine)")
    doc = {"speedup_2_workers": serial1 / ray2, "speedup_vs_2_threads": serial2 / ray2,
           "overhead_s_per_task": overhead, "identical": identical, "seconds": runs, "passes": passes,
           "views": args.views, "width": W, "height": H, "ray_startup_s": startup, "load_1min": os.getloadavg()[0],
           "projection_24_views_4096x3000_min": {str(w): s / 60 for w, s in proj.items()},
           "cost_per_pass_s_full_res": full_cost}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(json.dumps(doc))


if __name__ == "__main__":
    main()
