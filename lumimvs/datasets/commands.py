"""``lumimvs diligent ...``: DiLiGenT-MV data (real or virtual), training for it, reconstruction.

The options of ``synth``, ``train`` and ``reconstruct`` that set a config field are generated from
``SynthConfig``, ``DiligentTrainConfig`` and ``DiligentReconstructConfig`` (with the PatchMatch
fields it had options for; ``lumimvs.cli_config``). Those configs leave some fields undocumented:
their help is the same-named field's docstring of ``TrainConfig`` / ``SimulateConfig``, or written
out in the tables below."""

from __future__ import annotations

import json
from pathlib import Path

import click

from lumimvs.cli_config import ConfigOptions, build, field_docs, help_text
from lumimvs.cli_types import OUT_DIR, POSITIVE
from lumimvs.datasets.diligent_synth import SynthConfig
from lumimvs.datasets.diligent_train import DiligentTrainConfig
from lumimvs.datasets.measurements import MEASUREMENTS
from lumimvs.datasets.reconstruct import DiligentReconstructConfig
from lumimvs.mvs.config import PatchMatchConfig
from lumimvs.train.config import TrainConfig


def _help_from(cls: type, names) -> dict:
    """``{field: {"help": ...}}``: the docstrings of ``cls``'s fields ``names``, for the same-named
    fields of a config that documents none."""
    docs = field_docs(cls)
    return {f: {"help": help_text(docs[f])} for f in names}


#: ``diligent synth``: SynthConfig's fields declare their bounds; ``scene`` is typed here.
SYNTH_OPTIONS = {"scene": {"type": click.STRING, "help": "Built-in scene or scene JSON."}}  # the field takes a dict too
SYNTH = ConfigOptions(SynthConfig, exclude=("width", "height"), overrides=SYNTH_OPTIONS)  # both: --size W H

#: ``diligent train``: TrainConfig's docstrings for the fields DiligentTrainConfig leaves undocumented
#: (the same settings of the same trainer, with its bounds), and the older name of ``--noise-sigma``.
_TRAIN_HELP = _help_from(TrainConfig, ["steps_sensitive", "steps_insensitive", "steps_joint", "k", "lr", "lam",
                                       "reg_kind", "noise_sigma", "seed", "checkpoint_every", "log_every",
                                       "eval_batches", "device", "threads"])
DILIGENT_TRAIN = ConfigOptions(DiligentTrainConfig, exclude=("root", "object", "network"), overrides={
    **_TRAIN_HELP, "noise_sigma": {**_TRAIN_HELP["noise_sigma"], "aliases": ["--noise"]}})

#: ``diligent reconstruct``: DiligentReconstructConfig's own fields, and the PatchMatch options it had
#: (with its defaults, 4 sources and the best 2, shown).
DILIGENT_RECONSTRUCT = ConfigOptions(DiligentReconstructConfig, exclude=("patchmatch", "fusion"), overrides={
    "method": {"type": click.Choice(list(MEASUREMENTS)),  # its docstring names the code's table
               "help": "features: the learned transform (needs --model); mean-photo: the baseline image."},
    "pca_components": {"aliases": ["--pca"], "help": "Feature channels kept by the PCA."},
    "batch": {"help": "Pixels per network forward pass."},
    "device": {"help": "auto (CUDA if available), cpu or cuda."},
    "match_brightness": {"aliases": [" /--no-brightness-match"]},
})
_PM = DiligentReconstructConfig().patchmatch
DILIGENT_PATCHMATCH = ConfigOptions(
    PatchMatchConfig, prefix="patchmatch_", only=("window_radius", "num_iterations", "num_source_views", "top_k_views"),
    overrides={
        # at least one iteration here (PatchMatchConfig takes 0: the initial random maps)
        "num_iterations": {"type": click.IntRange(1, 1000), "aliases": ["--iterations"]},
        "num_source_views": {"aliases": ["--source-views"], "show_default": str(_PM.num_source_views)},
        "top_k_views": {"aliases": ["--top-k"], "show_default": str(_PM.top_k_views)},
    })

_ROOT = click.option("--root", type=click.Path(path_type=Path), required=True,
                     help="DiLiGenT-MV root: the folder holding mvpmsData/ (or mvpmsData itself).")
_OBJECT = click.option("--object", "obj_name", required=True, help="Object name: bear, buddha, cow, pot2, reading, ...")


def register(cli: click.Group) -> None:
    """Add the ``diligent`` command group to the ``lumimvs`` group."""

    @cli.group("diligent")
    def diligent():
        """DiLiGenT-MV: read the benchmark, write a virtual one, train and reconstruct for it."""

    @diligent.command("synth")
    @click.option("--out", type=OUT_DIR, required=True, help="Root to write (ROOT/mvpmsData/<obj>PNG).")
    @_OBJECT
    @click.option("--size", type=(click.IntRange(min=8), click.IntRange(min=8)), default=(612, 512), show_default=True,
                  metavar="W H", help="Photo size in pixels.")
    @SYNTH
    @click.option("--overwrite", is_flag=True, help="Replace an existing object folder.")
    @click.option("--quiet", is_flag=True, help="No progress bar.")
    def synth(out, obj_name, size, overwrite, quiet, **params):
        """Photograph a built-in scene as a DiLiGenT-MV object (96 camera-fixed lights, turntable views)."""
        from lumimvs.datasets.diligent_synth import write_object

        stats = {}
        cfg = build(SynthConfig, {**SYNTH.take(params), "width": size[0], "height": size[1]})
        path = write_object(out, obj_name, cfg, overwrite=overwrite, progress=not quiet, stats=stats)
        click.echo(f"wrote {path}: {cfg.views} views x 96 photos, {size[0]} x {size[1]}, scene {stats['scene']} "
                   f"({stats['seconds']:.1f} s)")

    @diligent.command("show")
    @_ROOT
    @_OBJECT
    @click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
    def show(root, obj_name, as_json):
        """Check every file of an object and summarise it (cameras, lights, turntable angles)."""
        import numpy as np

        from lumimvs.datasets.diligent_mv import open_object

        obj = open_object(root, obj_name)
        theta, axis = obj.view_angles()
        mesh = obj.mesh()
        inten = np.stack([v.light_intensities for v in obj.views])
        dirs = obj.views[0].light_dirs
        off_axis = np.degrees(np.arccos(np.clip(-dirs[:, 2], -1, 1)))
        dist = float(np.mean([np.linalg.norm(v.center - mesh.bounds.mean(0)) for v in obj.views]))
        summary = {
            "folder": str(obj.directory), "views": obj.num_views, "width": obj.width, "height": obj.height,
            "K": obj.K.tolist(), "distortion": obj.dist.tolist(), "lights": 96,
            "light_off_axis_deg": [float(off_axis.min()), float(off_axis.max())],
            "light_intensity_range": [float(inten.min()), float(inten.max())],
            "turntable_axis": axis.tolist(), "turntable_deg": np.degrees(theta).tolist(),
            "camera_distance_mm": dist, "mesh_vertices": int(len(mesh.vertices)), "mesh_faces": int(len(mesh.faces)),
            "mesh_bounds_mm": mesh.bounds.tolist(),
        }
        if as_json:
            click.echo(json.dumps(summary, indent=2))
            return
        steps = np.degrees(np.diff(theta))
        rows = [
            ("folder", summary["folder"]),
            ("views", f"{obj.num_views} x 96 photos, {obj.width} x {obj.height}, 16-bit RGB"),
            ("intrinsics", f"fx {obj.K[0, 0]:.1f}, fy {obj.K[1, 1]:.1f}, centre ({obj.K[0, 2]:.1f}, {obj.K[1, 2]:.1f})"
                           + (", distortion " + np.array2string(obj.dist, precision=4) if np.any(obj.dist) else "")),
            ("lights", f"96 per view, {off_axis.min():.1f}..{off_axis.max():.1f} deg off the viewing axis, "
                       f"intensity {inten.min():.3g}..{inten.max():.3g}"),
            ("turntable", f"axis {np.round(axis, 4).tolist()}, steps {steps.min():.2f}..{steps.max():.2f} deg"),
            ("camera distance", f"{dist:.1f} mm from the mesh centre"),
            ("mesh", f"{len(mesh.vertices)} vertices, {len(mesh.faces)} faces, extent "
                     f"{np.round(mesh.bounds[1] - mesh.bounds[0], 1).tolist()} mm"),
        ]
        for k, v in rows:
            click.echo(f"{k:>16}  {v}")

    @diligent.command("train")
    @_ROOT
    @_OBJECT
    @click.option("--out", type=OUT_DIR, required=True, help="Run folder.")
    @click.option("--steps", type=click.IntRange(min=1), default=None,
                  help="Total steps, split 1:1:3 over the phases like the paper (default 100K); --steps-sensitive, "
                       "--steps-insensitive and --steps-joint override its split.")
    @DILIGENT_TRAIN
    @click.option("--resume", is_flag=True, help="Continue the run in --out from its checkpoint.")
    @click.option("--overwrite", is_flag=True, help="Delete the run in --out and start over.")
    @click.option("--quiet", is_flag=True, help="No progress bar.")
    def train(root, obj_name, out, steps, resume, overwrite, quiet, **params):
        """Train the raw-input network (all measurements into both branches, no pattern layer) on samples
        lit by this object's own calibrated lights and seen from its own cameras."""
        from lumimvs.datasets.diligent_train import run
        from lumimvs.train.config import split_steps

        if resume and overwrite:
            raise click.UsageError("give either --resume or --overwrite, not both")
        fields = DILIGENT_TRAIN.take(params)
        split = split_steps(steps) if steps is not None else {}
        cfg = build(DiligentTrainConfig, {**split, **fields, "root": str(root), "object": obj_name})
        try:
            run_dir = run(cfg, out, resume=resume, overwrite=overwrite, progress=not quiet)
        except KeyboardInterrupt:
            click.echo(f"interrupted; checkpoint in {out / 'checkpoints' / 'last.pt'}; continue with --resume", err=True)
            raise click.exceptions.Abort() from None
        card = run_dir / "model" / "model.json"
        if card.is_file():
            h = json.loads(card.read_text()).get("heldout_loss", {})
            click.echo(f"wrote {run_dir / 'model'}: held-out L_main {h.get('l_main', float('nan')):.2f} "
                       f"+- {h.get('stderr', float('nan')):.2f} (k = {h.get('k')}, {h.get('batches')} batches)")

    @diligent.command("reconstruct")
    @_ROOT
    @_OBJECT
    @click.option("--out", type=OUT_DIR, required=True, help="Reconstruction folder.")
    @DILIGENT_RECONSTRUCT
    @DILIGENT_PATCHMATCH
    @click.option("--min-pixels", type=click.IntRange(min=1), default=None,
                  help="Fusion: pixels a point needs (min_num_pixels; default: lumimvs's fusion default).")
    @click.option("--overwrite", is_flag=True, help="Redo every stage.")
    @click.option("--quiet", is_flag=True)
    def reconstruct(root, obj_name, out, min_pixels, overwrite, quiet, **params):
        """Photos -> images (features + PCA, or the mean photo) -> PatchMatch -> fusion -> OUT/points.ply."""
        from lumimvs.datasets.reconstruct import reconstruct as run_rec
        from lumimvs.mvs.fusion import FusionConfig

        pm = build(PatchMatchConfig, {**_PM.to_dict(), **DILIGENT_PATCHMATCH.take(params)})
        fusion = FusionConfig() if min_pixels is None else FusionConfig(min_num_pixels=min_pixels)
        cfg = build(DiligentReconstructConfig, {**DILIGENT_RECONSTRUCT.take(params), "patchmatch": pm, "fusion": fusion})
        ply = run_rec(cfg, root, obj_name, out, overwrite=overwrite, progress=not quiet)
        doc = json.loads((Path(out) / "reconstruct.json").read_text())
        t = doc["timings"]
        click.echo(f"wrote {ply}: {doc['points']} points (features {t['features_s']:.1f} s, "
                   f"PatchMatch {t['patchmatch_s']:.1f} s, fusion {t['fusion_s']:.1f} s)")

    @diligent.command("evaluate")
    @_ROOT
    @_OBJECT
    @click.option("--points", type=click.Path(path_type=Path), required=True,
                  help="points.ply, or a reconstruction folder holding it.")
    @click.option("--tau", "taus", type=POSITIVE, multiple=True, default=(1.0,), show_default=True,
                  help="Distance threshold(s), mm; repeat for several.")
    @click.option("--out", type=OUT_DIR, default=None,
                  help="Folder for metrics.json and errors.ply (default: next to the points).")
    @click.option("--overwrite", is_flag=True, help="Replace an earlier evaluation's metrics.json and errors.ply.")
    def evaluate(root, obj_name, points, taus, out, overwrite):
        """Accuracy / completeness / F-score (fractions) at tau mm against mesh_Gt.ply."""
        from lumimvs.datasets.reconstruct import evaluate as run_eval

        if points.is_dir():
            points = points / "points.ply"
        out = out or points.parent
        m = run_eval(points, root, obj_name, taus, out_dir=out, overwrite=overwrite)
        for i, tau in enumerate(m["tau"]):
            click.echo(f"tau {tau:g} mm: accuracy {m['accuracy'][i]:.4f}, completeness {m['completeness'][i]:.4f}, "
                       f"F {m['fscore'][i]:.4f}")
        click.echo(f"{m['n_points']} points, chamfer {m['chamfer']:.3f} mm; wrote {out / 'metrics.json'}")
