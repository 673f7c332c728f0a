"""DiLiGenT-MV mode speed: training steps per second and reconstruction seconds on one object.

Runs the library functions ``lumimvs diligent train`` / ``reconstruct`` use
(``lumimvs.train.diligent.run``, ``lumimvs.datasets.reconstruct.reconstruct``) on one object:

* a short timed training run (``--steps``, split 1:1:3 over the phases like the real schedule, so
  all three phases are timed); steps/s is taken from the trainer's own log windows (the step loop
  only), and the wall time of the whole call (object loading, held-out evaluation, model writing)
  is reported next to it;
* a reconstruction with that model (features method): the seconds of the features stage (photos ->
  network -> PCA), of PatchMatch and of fusion, as the reconstruction records them.

The object is read from ``--root``/``--object``; if absent it is synthesised there first (20 views,
612 x 512 like the benchmark, or 204 x 170 with ``--quick``; at 612 x 512 that takes ~20 min on one
core, so keep the root and pass it again). The model of so few steps is not a good one: only the
timings matter here, and they do not depend on the weights.

    python benchmarks/diligent_speed.py [--quick] [--root R --object NAME] [--steps 300] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, print_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="204 x 170 photos instead of 612 x 512 (if synthesising)")
    ap.add_argument("--root", type=Path, default=None,
                    help="DiLiGenT-MV root (default runs/diligent_synth_WxH; synthesised into if the object is absent)")
    ap.add_argument("--object", default="blob")
    ap.add_argument("--views", type=int, default=20, help="views if synthesising")
    ap.add_argument("--steps", type=int, default=300, help="steps of the timed training run")
    ap.add_argument("--lights", type=int, default=96)
    ap.add_argument("--out", type=Path, default=Path("runs/diligent_speed"), help="scratch folder (replaced)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()

    import torch

    from lumimvs.datasets.diligent_mv import open_object
    from lumimvs.datasets.diligent_synth import SynthConfig, write_object
    from lumimvs.datasets.diligent_train import DiligentTrainConfig, run
    from lumimvs.datasets.reconstruct import DiligentReconstructConfig, reconstruct
    from lumimvs.train.config import split_steps

    torch.set_num_threads(args.threads)
    size = (204, 170) if args.quick else (612, 512)
    root = args.root or Path(f"runs/diligent_synth_{size[0]}x{size[1]}")
    synth_s = None
    try:
        obj = open_object(root, args.object)
    except Exception as e:   # noqa: BLE001 -- not readable means "not there yet"; the writer refuses a real clash
        print(f"{args.object!r} not readable under {root} ({type(e).__name__}); synthesising {size[0]} x {size[1]}, "
              f"{args.views} views", flush=True)
        stats: dict = {}
        write_object(root, args.object, SynthConfig(width=size[0], height=size[1], views=args.views),
                     progress=not args.quiet, stats=stats)
        synth_s = stats.get("seconds")
        obj = open_object(root, args.object)
    W, H, V = obj.width, obj.height, obj.num_views
    print(f"object {obj.directory}: {V} views, {W} x {H}", flush=True)

    # fresh scratch each time: a reused run or reconstruction would time nothing
    if args.out.exists():
        shutil.rmtree(args.out)
    run_dir, rec_dir = args.out / "run", args.out / "rec"
    cfg = DiligentTrainConfig(root=str(root), object=args.object, lights=args.lights, device=args.device,
                              threads=args.threads, eval_batches=10, log_every=max(1, args.steps // 30))
    for key, val in split_steps(args.steps).items():
        setattr(cfg, key, val)
    t0 = time.perf_counter()
    run(cfg, run_dir, progress=not args.quiet)
    train_wall = time.perf_counter() - t0
    log = [json.loads(ln) for ln in (run_dir / "log.jsonl").read_text().splitlines() if ln.strip()]
    # pool the log windows: total steps over total loop time (each window's time is n / steps_per_s)
    by_phase: dict[str, list[float]] = {}
    for rec in log:
        if rec.get("steps_per_s"):
            s = by_phase.setdefault(rec["phase"], [0.0, 0.0])
            s[0] += rec["n"]
            s[1] += rec["n"] / rec["steps_per_s"]
    steps_loop = sum(s[0] for s in by_phase.values())
    secs_loop = sum(s[1] for s in by_phase.values())
    train_sps = steps_loop / secs_loop

    rcfg = DiligentReconstructConfig(method="features", model=str(run_dir), device=args.device)
    t0 = time.perf_counter()
    reconstruct(rcfg, root, args.object, rec_dir, progress=not args.quiet)
    rec_wall = time.perf_counter() - t0
    rdoc = json.loads((rec_dir / "reconstruct.json").read_text())
    t = rdoc["timings"]
    rec_s = t["features_s"] + t["patchmatch_s"] + t["fusion_s"]

    rows = [{"stage": f"train, phase {ph}", "value": f"{s[0] / s[1]:.1f} steps/s", "detail": f"{int(s[0])} steps"}
            for ph, s in by_phase.items()]
    rows += [
        {"stage": "train, all phases", "value": f"{train_sps:.1f} steps/s",
         "detail": f"{int(steps_loop)} steps; whole call {train_wall:.1f} s"},
        {"stage": "features (network + PCA)", "value": f"{t['features_s']:.1f} s", "detail": f"{V} views"},
        {"stage": "PatchMatch", "value": f"{t['patchmatch_s']:.1f} s",
         "detail": f"{t['patchmatch_s'] / V:.1f} s per view"},
        {"stage": "fusion", "value": f"{t['fusion_s']:.1f} s", "detail": f"{rdoc['points']} points"},
        {"stage": "reconstruction total", "value": f"{rec_s:.1f} s", "detail": f"whole call {rec_wall:.1f} s"},
    ]
    print(f"{obj.directory.name}: {V} views at {W} x {H}, {args.lights} lights, {args.threads} torch thread(s), "
          f"device {args.device}")
    print_table(rows, ["stage", "value", "detail"])
    # 100K steps is the paper's schedule; says what the measured rate means for a real training
    print(f"at this rate the paper's 100K-step schedule takes {100_000 / train_sps / 3600:.1f} h")
    finish("diligent_speed", {
        "root": str(root), "object": args.object, "width": W, "height": H, "views": V, "lights": args.lights,
        "threads": args.threads, "device": args.device, "synth_seconds": synth_s,
        "train_steps": args.steps, "train_steps_per_s": train_sps,
        "train_steps_per_s_by_phase": {ph: s[0] / s[1] for ph, s in by_phase.items()}, "train_call_seconds": train_wall,
        "features_seconds": t["features_s"], "patchmatch_seconds": t["patchmatch_s"], "fusion_seconds": t["fusion_s"],
        "reconstruct_seconds": rec_s, "reconstruct_call_seconds": rec_wall, "points": rdoc["points"],
    })


if __name__ == "__main__":
    main()
