"""CLI: ``lumimvs reconstruct`` and ``lumimvs evaluate``.

``reconstruct``'s feature and PatchMatch options are generated from ``FeatureConfig`` and
``PatchMatchConfig`` (``lumimvs.cli_config``): a field added with a docstring is an option, its
docstring the help, its bounds its type; the tables below give the names older than the generator."""

from __future__ import annotations

import json
from pathlib import Path

import click

from lumimvs.cli_config import ConfigOptions, build
from lumimvs.cli_types import OUT_DIR, POSITIVE
from lumimvs.features.commands import FEATURE_NAMES
from lumimvs.features.transform import FeatureConfig
from lumimvs.mvs.config import PatchMatchConfig

#: Metavars and the older names of ``PatchMatchConfig``'s options (the bounds are its fields').
PATCHMATCH_NAMES = {
    **{f: {"metavar": "MM"} for f in ("depth_min", "depth_max")},
    **{f: {"metavar": "X Y Z"} for f in ("working_volume_min", "working_volume_max")},
    # the docstring's first sentence leaves out what None (the default) means on the command line
    "mean_sigma": {"help": "Window-mean term of the cost, relative to the image RMS; 0: NCC only (COLMAP). "
                   "Default: 0.5 for learned features, 0 for photos."},
    **{f: {"metavar": "DEG"} for f in ("min_triangulation_angle", "filter_min_triangulation_angle")},
    "num_iterations": {"aliases": ["--iterations"]},
    "geom_consistency": {"aliases": [" /--no-geom"]},
    "geom_num_iterations": {"aliases": ["--geom-iterations"]},
    "num_source_views": {"aliases": ["--source-views"]},
    "propagation_distances": {"metavar": "PX"},
    "seed": {"name": "--patchmatch-seed"},  # FeatureConfig has a seed too
}
#: ``reconstruct``'s PatchMatch options: every ``PatchMatchConfig`` field but the unused one.
PATCHMATCH = ConfigOptions(PatchMatchConfig, prefix="patchmatch_", exclude=("incident_angle_sigma",),
                           overrides=PATCHMATCH_NAMES)
#: ``reconstruct``'s feature options: every ``FeatureConfig`` field, as ``lumimvs features`` has them.
FEATURES = ConfigOptions(FeatureConfig, prefix="features_",
                         overrides={**FEATURE_NAMES, "seed": {"name": "--feature-seed"}})


def executor_options(f):
    """``--executor``, ``--address``, ``--task-threads`` (``lumimvs.executors``)."""
    f = click.option("--task-threads", type=click.IntRange(1, 1024), default=None,
                     help="Threads per PatchMatch task (Ray: its num_cpus; default 1 for ray, all for serial).")(f)
    f = click.option("--address", default=None, help="Ray cluster to run on (ray start's address, or 'auto'); "
                     "default: start a local one.")(f)
    return click.option("--executor", type=click.Choice(["serial", "ray"]), default="serial", show_default=True,
                        help="Where the per-view PatchMatch tasks run: here one after another, or on Ray "
                             "(pip install 'lumimvs[ray]').")(f)


def register(cli: click.Group) -> None:
    cli.add_command(reconstruct)
    cli.add_command(evaluate)


@click.command()
@click.argument("capture", type=click.Path(path_type=Path))
@click.option("--out", type=OUT_DIR, required=True, help="Reconstruction folder.")
@FEATURES
@PATCHMATCH
@click.option("--adapt", "adapt_rounds", type=click.IntRange(1, 20), is_flag=False, flag_value=1, default=None,
              metavar="[ROUNDS]", help="Then adapt the network to this capture (self-supervised, on its confident "
              "points) and reconstruct again, ROUNDS times (default 1): OUT/adapt/points.ply (layout: lumimvs/adapt/run.py).")
@click.option("--features-from", type=click.Path(path_type=Path), default=None, metavar="REC",
              help="Reuse the feature maps of the reconstruction REC of this capture (hard-linked into a fresh "
              "--out): PatchMatch and fusion run again with this command's options, e.g. another --patchmatch-seed.")
@click.option("--overwrite", is_flag=True, help="Recompute every stage (default: resume finished work).")
@executor_options
def reconstruct(capture, out, adapt_rounds, features_from, overwrite, executor, address, task_threads, **params):
    """Capture -> features -> PatchMatch -> fusion: writes OUT/points.ply (object frame, mm).

    --method oracle matches view-invariant texture made from a simulated capture's ground truth:
    what the stereo itself reaches on the scene."""
    from lumimvs.pipeline import ReconstructConfig, run

    if features_from is not None and adapt_rounds is not None:
        raise click.UsageError("--features-from does not combine with --adapt (its rounds recompute the features)")
    cfg = ReconstructConfig(features=build(FeatureConfig, FEATURES.take(params)),
                            patchmatch=build(PatchMatchConfig, PATCHMATCH.take(params)))
    from lumimvs import executors

    with executors.get_executor(executor, address, task_threads) as ex, executors.use(ex):
        if adapt_rounds is None:
            click.echo(f"wrote {run(cfg, capture, out, overwrite=overwrite, features_from=features_from)}")
            return
        from lumimvs.adapt import AdaptConfig, adapt

        result = adapt(capture, out, cfg, AdaptConfig(rounds=adapt_rounds), overwrite=overwrite)
    for line in result.warnings:
        click.echo(line, err=True)
    click.echo(f"wrote {result.points} ({result.seconds:.0f} s of adaptation)")


@click.command()
@click.argument("points", type=click.Path(path_type=Path))
@click.option("--gt", "capture", type=click.Path(path_type=Path), required=True, help="Simulated capture with gt/.")
@click.option("--tau", "taus", type=POSITIVE, multiple=True, help="Distance threshold(s), mm (default 1; repeatable).")
@click.option("--out", type=OUT_DIR, default=None, help="Folder for metrics.json, errors.ply, errors.png "
              "(default: next to POINTS).")
@click.option("--overwrite", is_flag=True, help="Replace an earlier evaluation's metrics.json, errors.ply, errors.png.")
@click.option("--json", "as_json", is_flag=True, help="End with one JSON line (first tau).")
def evaluate(points, capture, taus, out, overwrite, as_json):
    """Accuracy / completeness / F-score of a point cloud, or of a mesh (a PLY with faces, OBJ, STL:
    accuracy from area-weighted samples, and the Chamfer distance), against a simulated capture's
    ground truth."""
    from lumimvs.evaluate.against_gt import evaluate_reconstruction

    taus = list(taus) or [1.0]
    if is_mesh(points):
        m = _evaluate_mesh(points, capture, taus, out or points.parent, overwrite)
    else:
        m = evaluate_reconstruction(points, capture, taus, out_dir=out or points.parent, overwrite=overwrite)
    for i, t in enumerate(taus):
        click.echo(f"tau {t:g} mm: accuracy {100 * m['accuracy'][i]:.1f} %  completeness {100 * m['completeness'][i]:.1f} %  "
                   f"F {100 * m['fscore'][i]:.1f} %  ({m['n_points']} points)")
    if "chamfer" in m:
        click.echo(f"Chamfer distance {m['chamfer']:.3f} mm")
    if as_json:
        line = {"accuracy": m["accuracy"][0], "completeness": m["completeness"][0], "fscore": m["fscore"][0],
                "tau": taus[0], "n_points": m["n_points"], "taus": taus, "per_tau": {
                    "accuracy": m["accuracy"], "completeness": m["completeness"], "fscore": m["fscore"]}}
        if "chamfer" in m:
            line["chamfer"] = m["chamfer"]
        click.echo(json.dumps(line))


def is_mesh(path: Path) -> bool:
    """Whether ``path`` holds a surface rather than points: a PLY with a non-empty face element, or a
    mesh format (OBJ, STL, OFF, GLB)."""
    if path.suffix.lower() != ".ply":
        return path.suffix.lower() in (".obj", ".stl", ".off", ".glb")
    try:
        with open(path, "rb") as f:
            head = f.read(65536).split(b"end_header", 1)[0]
    except OSError:
        return False  # the points reader names the problem
    for line in head.splitlines():
        words = line.split()
        if len(words) == 3 and words[0] == b"element" and words[1] == b"face":
            return words[2].isdigit() and int(words[2]) > 0
    return False


def _evaluate_mesh(mesh: Path, capture: Path, taus: list[float], out: Path, overwrite: bool) -> dict:
    """``OUT/mesh_metrics.json`` of a mesh (``evaluate.mesh_metrics``), refused if it exists unless
    ``overwrite``."""
    from lumimvs.evaluate.mesh_metrics import evaluate_mesh_against_capture
    from lumimvs.io.files import check_writable, write_json_atomic

    dest = check_writable(Path(out) / "mesh_metrics.json", overwrite)
    m = evaluate_mesh_against_capture(mesh, capture, taus)
    write_json_atomic(dest, m)
    return m
