"""The paper's ``table:error`` on our scenes: every built-in scene x the three methods (learned
``features``, ``fullon`` photos, ``albedo-normal``), accuracy / completeness / F-score at tau = 0.5,
1 and 2 mm, through the same PatchMatch and fusion. With ``--noise``, also the paper's
``fig:robustness``: the features method with measurements multiplied by N(1, sigma).

    python benchmarks/quality.py [--quick] [--scenes a,b] [--noise 0,0.01,0.05] [--model M] [--out runs/quality]

Captures and reconstructions are cached under ``--out`` (reruns resume; the layout is the demo's,
so ``--out`` can point at a demo folder: ``OUT/0.125-24v/glossy-blob`` -> ``out/demo``). Prints a markdown table
(paste it into docs/results.md), writes ``benchmarks/results/quality.json`` (``quality-quick.json``
with ``--quick``, ``quality-model.json`` with a ``--model`` other than the shipped one, so that a
smoke run or a candidate model does not replace the full table's record; a copy goes to
``OUT/TAG/``, next to the cache, so that concurrent runs with other ``--out`` each keep theirs), and ends with the line
``{"tau": 1.0, "results": {SCENE: {METHOD: {"accuracy": a, "completeness": c, "fscore": f}}}}``.
``--quick``: 1/32 scale (128 x 94), 12 views, no shadows, window radius 3, 3 iterations, taus
2.5 / 5 mm (a pixel is ~2.4 mm there).
``--adapt [ROUNDS]``: a ``features+adapt`` row per scene (``lumimvs reconstruct --adapt``, on the
features reconstruction).
``--renderer mitsuba [--spp N]``: the photos from Mitsuba 3 (``lumimvs simulate --renderer mitsuba``);
the default scenes are then those it can render (glossy-blob and the ``mitsuba-*`` scenes), the
cache is ``OUT/TAG-mitsuba-Nspp/``, the record ``quality-mitsuba.json`` (``--quick``: 1/8 scale,
Mitsuba's pixels must stay square; 6 views, 16 spp).
``--capture SCENE=DIR`` (repeatable): reconstruct the capture in ``DIR`` for ``SCENE`` instead of
simulating one (a capture rendered before, e.g. by ``lumimvs simulate --renderer mitsuba``, or a
real one with a ground truth in ``DIR/gt``); the table then holds only the scenes named so, and
the record is ``quality-captures.json`` (with ``--renderer mitsuba``: ``quality-mitsuba.json``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import write_record  # noqa: E402

from lumimvs.capture.scenes import scene_names  # noqa: E402
from lumimvs.demo import DemoConfig, headline, reconstruct_config, run_scene, simulate_capture  # noqa: E402
from lumimvs.errors import LumimvsError  # noqa: E402
from lumimvs.model.network import load_model, resolve_model_dir  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small scale and few views (minutes)")
    ap.add_argument("--scenes", default=None, help="comma-separated subset of the built-in scenes")
    ap.add_argument("--methods", default="features,fullon,albedo-normal",
                    help="comma-separated; 'oracle' adds view-invariant texture from the ground truth (the stereo's ceiling)")
    ap.add_argument("--scale", type=float, default=0.125)
    ap.add_argument("--views", type=int, default=None, help="turntable views (default: the rig's, 24)")
    ap.add_argument("--noise", default=None, help="comma-separated sigmas of the robustness study (features only)")
    ap.add_argument("--model", default="default",
                    help="model folder of the features method (default: the shipped model); captures photograph its patterns")
    ap.add_argument("--threads", type=int, default=None, help="torch / numba threads")
    ap.add_argument("--out", type=Path, default=Path("runs/quality"))
    ap.add_argument("--renderer", choices=("lumimvs", "mitsuba"), default="lumimvs",
                    help="who renders the photos (mitsuba: an independent path tracer)")
    ap.add_argument("--adapt", type=int, nargs="?", const=1, default=None, metavar="ROUNDS",
                    help="also adapt the features to each capture (lumimvs reconstruct --adapt), ROUNDS rounds")
    ap.add_argument("--spp", type=int, default=None, help="Mitsuba samples per pixel (default 64, --quick 16)")
    ap.add_argument("--capture", action="append", default=[], metavar="SCENE=DIR",
                    help="use this existing capture for SCENE instead of simulating one (repeatable)")
    args = ap.parse_args(argv)
    given = {}
    for item in args.capture:
        scene, sep, folder = item.partition("=")
        if not sep or not Path(folder, "capture.json").is_file():
            sys.exit(f"quality.py: --capture {item!r}: want SCENE=DIR with a capture.json in DIR")
        given[scene] = Path(folder)
    mitsuba = args.renderer == "mitsuba"
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if "features" in args.methods.split(","):
        try:  # a bad --model fails here, before any capture is written
            load_model(resolve_model_dir(args.model))
        except LumimvsError as e:
            sys.exit(f"quality.py: --model: {e}")
    if given:
        scenes = list(given)
    elif args.scenes:
        scenes = args.scenes.split(",")
    elif mitsuba:  # the scenes whose materials it renders (lumimvs/capture/mitsuba_render.py)
        scenes = ["glossy-blob"] + [s for s in scene_names() if s.startswith("mitsuba-")]
    else:
        scenes = [s for s in scene_names() if not s.startswith("mitsuba-")]
    base = dict(scale=args.scale, views=args.views, methods=tuple(args.methods.split(",")), model=args.model)
    if args.quick:
        base.update(scale=1 / 32, views=12, taus=(2.5, 5.0), window_radius=3, num_iterations=3,
                    simulate={"shadows": False, "supersample": 1})
    if mitsuba:
        spp = args.spp or (16 if args.quick else 64)
        if args.quick:
            base.update(scale=0.125, views=6)
        base["simulate"] = {**base.get("simulate", {}), "renderer": "mitsuba", "spp": spp}
    tag = "quick" if args.quick else f"{base['scale']:g}-{base['views'] or 24}v"
    if mitsuba:
        tag += f"-mitsuba-{spp}spp"
    results, rows, t0 = {}, [], time.perf_counter()
    for scene in scenes:
        cfg = DemoConfig(scene=scene, **base)
        root = args.out / tag / scene
        cap = given[scene] if scene in given else simulate_capture(cfg, root / "capture")
        results[scene] = run_scene(cfg, cap, root)
        if args.adapt and "features" in results[scene]:
            results[scene]["features+adapt"] = adapt_scene(cfg, cap, root / "features", args.adapt)
        for method, r in results[scene].items():
            rows.append((scene, method, r))
        print(_table(rows), flush=True)
    robustness = {}
    if args.noise:
        scene = scenes[0]
        for sigma in (float(s) for s in args.noise.split(",")):
            if sigma == 0 and "features" in results[scene]:
                robustness[sigma] = results[scene]["features"]  # the table's own run
                continue
            cfg = DemoConfig(scene=scene, **{**base, "methods": ("features",)}, measurement_noise=sigma)
            root = args.out / tag / scene
            cap = given.get(scene, root / "capture")
            robustness[sigma] = run_scene(cfg, cap, root, suffix=f"-noise{sigma:g}")["features"]
        print(_noise_table(scene, robustness))
    taus = DemoConfig(**base).taus
    tau = 1.0 if 1.0 in taus else taus[0]
    line = {"tau": tau, "results": {s: headline(r, tau) for s, r in results.items()}}
    name = "quality-quick" if args.quick else "quality" if args.model == "default" else "quality-model"
    if mitsuba:
        name = name.replace("quality", "quality-mitsuba", 1)
    elif given:  # someone else's photos: not the built-in table's record
        name = name.replace("quality", "quality-captures", 1)
    write_record(name, {**line, "full": results, "robustness": {str(k): v for k, v in robustness.items()},
                        "config": base, "model": str(args.model), "quick": args.quick,
                        "seconds": time.perf_counter() - t0}, also=args.out / tag)
    print(json.dumps(line))


def adapt_scene(cfg: DemoConfig, capture: Path, rec: Path, rounds: int) -> dict:
    """``lumimvs reconstruct --adapt`` on the scene's features reconstruction, evaluated like the others."""
    from lumimvs.adapt import AdaptConfig, adapt
    from lumimvs.evaluate.against_gt import evaluate_reconstruction

    res = adapt(capture, rec, reconstruct_config(cfg, "features"), AdaptConfig(rounds=rounds))
    for line in res.warnings:
        print(f"{rec}: {line}", file=sys.stderr)
    m = evaluate_reconstruction(res.points, capture, list(cfg.taus), out_dir=res.points.parent, overwrite=True)
    return {"accuracy": m["accuracy"], "completeness": m["completeness"], "fscore": m["fscore"],
            "taus": list(cfg.taus), "n_points": m["n_points"], "points": str(res.points), "seconds": res.seconds}


def _table(rows) -> str:
    taus = rows[0][2]["taus"]
    out = ["| scene | method | points | " + " | ".join(f"acc / comp / F @ {t:g} mm (%)" for t in taus) + " |",
           "|---|---|---|" + "---|" * len(taus)]
    for scene, method, r in rows:
        cells = [f"{100 * a:.1f} / {100 * c:.1f} / {100 * f:.1f}" for a, c, f in zip(r["accuracy"], r["completeness"], r["fscore"])]
        out.append(f"| {scene} | {method} | {r['n_points']} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def _noise_table(scene, robustness) -> str:
    taus = next(iter(robustness.values()))["taus"]
    i = taus.index(1.0) if 1.0 in taus else 0
    out = [f"| noise sigma | accuracy @ {taus[i]:g} mm | completeness @ {taus[i]:g} mm |", "|---|---|---|"]
    for sigma, r in robustness.items():
        out.append(f"| {100 * sigma:g} % | {100 * r['accuracy'][i]:.1f} % | {100 * r['completeness'][i]:.1f} % |")
    return f"robustness ({scene}, features method)\n" + "\n".join(out)


if __name__ == "__main__":
    main()
