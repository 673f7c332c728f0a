"""DiLiGenT-MV lights sweep (the paper's fig:curve / fig:4lights) on one object, real or synthetic.

For each light count (default 96 48 24 12 8 4: the fixed farthest-point subsets of ``lumimvs
diligent train --lights``) this trains a raw-input model, reconstructs the object with the learned
features and evaluates the points against ``mesh_Gt.ply``; the mean-photo baseline is reconstructed
and evaluated once (it uses all 96 photos, so it does not depend on the light count). It prints
accuracy / completeness / F at each tau, writes a plot (accuracy and completeness at 1 mm vs the
number of lights, baseline dashed) and a JSON record.

Everything lives under ``--out`` (runN/, recN/, mean-photo/) and is resumed: a finished model,
reconstruction or evaluation is reused, an interrupted training continues from its checkpoint and
an interrupted reconstruction from its finished stages. A reused run must have been trained with
the same configuration (the trainer refuses otherwise).

If the object is missing under ``--root`` a synthetic one is written first (``--size``, ``--views``).

    python benchmarks/diligent_sweep.py --root /tmp/e2 --object blob --size 204 170 --steps 2000
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, print_table

REPO = Path(__file__).resolve().parent.parent


def ensure_object(root: Path, name: str, size: tuple[int, int], views: int, quiet: bool) -> dict:
    """Open the object, synthesising it first if absent; returns its size for the record."""
    from lumimvs.datasets.diligent_mv import open_object
    from lumimvs.datasets.diligent_synth import SynthConfig, write_object

    try:
        obj = open_object(root, name)
        synth_s = None
    except Exception as e:   # noqa: BLE001 -- any failure to open means "not there (yet)"; the writer refuses real clashes
        print(f"object {name!r} not readable under {root} ({type(e).__name__}); synthesising {size[0]} x {size[1]}, "
              f"{views} views", flush=True)
        stats: dict = {}
        write_object(root, name, SynthConfig(width=size[0], height=size[1], views=views), progress=not quiet,
                     stats=stats)
        obj = open_object(root, name)
        synth_s = stats.get("seconds")
    if (obj.width, obj.height, obj.num_views) != (size[0], size[1], views):
        # an existing folder wins over the requested size; say so rather than silently mislabel the record
        print(f"note: using the existing object as it is: {obj.width} x {obj.height}, {obj.num_views} views", flush=True)
    return {"width": obj.width, "height": obj.height, "views": obj.num_views, "synth_seconds": synth_s}


def train_model(args, lights: int, run_dir: Path) -> dict:
    from lumimvs.datasets.diligent_train import DiligentTrainConfig, run
    from lumimvs.train.config import split_steps

    card = run_dir / "model" / "model.json"
    t0 = time.perf_counter()
    cfg = DiligentTrainConfig(root=str(args.root), object=args.object, lights=lights, seed=args.seed,
                              device=args.device, threads=args.threads, eval_batches=args.eval_batches)
    for key, val in split_steps(args.steps).items():
        setattr(cfg, key, val)
    if card.is_file():
        # finished: check it is the run this sweep asks for (same steps and lights) before reusing it
        saved = json.loads((run_dir / "config.json").read_text())["config"]
        for key in ("lights", "steps_sensitive", "steps_insensitive", "steps_joint", "seed"):
            if saved.get(key) != getattr(cfg, key):
                raise SystemExit(f"{run_dir}: finished run has {key} = {saved.get(key)}, this sweep wants "
                                 f"{getattr(cfg, key)}; use another --out or delete it")
        status = "reused"
    else:
        resume = (run_dir / "config.json").is_file()
        run(cfg, run_dir, resume=resume, progress=not args.quiet)
        status = "resumed" if resume else "trained"
    doc = json.loads(card.read_text())
    return {"status": status, "seconds": time.perf_counter() - t0,
            "heldout_l_main": doc.get("heldout_loss", {}).get("l_main")}


def reconstruct_eval(args, method: str, model: Path | None, rec_dir: Path) -> dict:
    from lumimvs.datasets.reconstruct import DiligentReconstructConfig, evaluate, reconstruct

    if (rec_dir / "reconstruct.json").is_file():
        rec_status = "reused"
    else:
        cfg = DiligentReconstructConfig(method=method, model=None if model is None else str(model), device=args.device)
        reconstruct(cfg, args.root, args.object, rec_dir, progress=not args.quiet)
        rec_status = "reconstructed"
    rec = json.loads((rec_dir / "reconstruct.json").read_text())
    mpath = rec_dir / "metrics.json"
    m = json.loads(mpath.read_text()) if mpath.is_file() else None
    if m is None or [float(t) for t in m["tau"]] != [float(t) for t in args.tau]:
        m = evaluate(rec_dir / "points.ply", args.root, args.object, args.tau, out_dir=rec_dir)
    return {"status": rec_status, "points": rec["points"], "timings": rec["timings"],
            "tau": m["tau"], "accuracy": m["accuracy"], "completeness": m["completeness"], "fscore": m["fscore"],
            "chamfer": m.get("chamfer")}


def plot(results: dict, baseline: dict, tau: float, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = sorted(results)
    i = [float(t) for t in baseline["tau"]].index(tau)
    fig, ax = plt.subplots(figsize=(5.5, 3.8), dpi=120)
    ax.plot(ns, [results[n]["accuracy"][i] for n in ns], "o-", color="C0", label="features: accuracy")
    ax.plot(ns, [results[n]["completeness"][i] for n in ns], "s-", color="C1", label="features: completeness")
    ax.axhline(baseline["accuracy"][i], ls="--", color="C0", alpha=0.7, label="mean photo: accuracy")
    ax.axhline(baseline["completeness"][i], ls="--", color="C1", alpha=0.7, label="mean photo: completeness")
    ax.set_xscale("log")
    ax.set_xticks(ns)
    ax.set_xticklabels([str(n) for n in ns])
    ax.minorticks_off()
    ax.set_xlabel("number of lights")
    ax.set_ylabel(f"fraction at tau = {tau:g} mm")
    ax.set_ylim(0, 1.02)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=Path("runs/diligent_synth"),
                    help="DiLiGenT-MV root (synthesised into if the object is absent)")
    ap.add_argument("--object", default="blob")
    ap.add_argument("--out", type=Path, default=Path("runs/diligent_sweep"))
    ap.add_argument("--lights", type=int, nargs="+", default=[96, 48, 24, 12, 8, 4])
    ap.add_argument("--steps", type=int, default=2000, help="training steps per model (split 1:1:3 like the paper)")
    ap.add_argument("--size", type=int, nargs=2, default=(204, 170), metavar=("W", "H"),
                    help="photo size if the object has to be synthesised")
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--tau", type=float, nargs="+", default=[0.5, 1.0, 2.0])
    ap.add_argument("--plot-tau", type=float, default=1.0)
    ap.add_argument("--plot", type=Path, default=REPO / "docs" / "diligent_lights.png")
    ap.add_argument("--eval-batches", type=int, default=20, help="held-out batches of each model card")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()
    if args.plot_tau not in args.tau:
        ap.error("--plot-tau must be one of --tau")

    import torch

    torch.set_num_threads(args.threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    t_start = time.perf_counter()
    obj_info = ensure_object(args.root, args.object, tuple(args.size), args.views, args.quiet)
    args.out.mkdir(parents=True, exist_ok=True)

    results, models = {}, {}
    for n in args.lights:
        print(f"--- {n} lights", flush=True)
        models[n] = train_model(args, n, args.out / f"run{n}")
        results[n] = reconstruct_eval(args, "features", args.out / f"run{n}", args.out / f"rec{n}")
        # partial record after each light count so an interrupted sweep still leaves numbers behind
        (args.out / "sweep.json").write_text(json.dumps({"models": models, "results": results}, indent=2) + "\n")
    print("--- mean-photo baseline", flush=True)
    baseline = reconstruct_eval(args, "mean-photo", None, args.out / "mean-photo")

    rows = []
    for label, r in [*((str(n), results[n]) for n in args.lights), ("mean photo", baseline)]:
        row = {"lights": label, "points": r["points"]}
        for i, tau in enumerate(r["tau"]):
            row[f"acc@{tau:g}"] = f"{r['accuracy'][i]:.3f}"
            row[f"comp@{tau:g}"] = f"{r['completeness'][i]:.3f}"
            row[f"F@{tau:g}"] = f"{r['fscore'][i]:.3f}"
        t = r["timings"]
        row["rec s"] = f"{t['features_s'] + t['patchmatch_s'] + t['fusion_s']:.0f}"
        row["train s"] = f"{models[int(label)]['seconds']:.0f}" if label.isdigit() else ""
        rows.append(row)
    cols = ["lights", "points"] + [f"{m}@{t:g}" for t in args.tau for m in ("acc", "comp", "F")] + ["train s", "rec s"]
    print_table(rows, cols)
    print("(train s / rec s: this invocation's seconds for training, or ~0 when reused; the reconstruction's own "
          "stage timings are in the record)")

    title = (f"{args.object}: {obj_info['views']} views, {obj_info['width']}x{obj_info['height']}, "
             f"{args.steps} steps per model")
    plot(results, baseline, args.plot_tau, args.plot, title)
    print(f"wrote {args.plot}")
    finish("diligent_sweep", {
        "root": str(args.root), "object": args.object, "object_info": obj_info, "steps": args.steps,
        "lights": args.lights, "tau": args.tau, "models": {str(k): v for k, v in models.items()},
        "features": {str(k): v for k, v in results.items()}, "mean_photo": baseline, "plot": str(args.plot),
        "seconds": time.perf_counter() - t_start,
    })


if __name__ == "__main__":
    main()
