"""``lumimvs batch``: many captures, each reconstructed into ``ROOT/<capture name>/`` exactly as its
own ``lumimvs reconstruct`` would, each capture's per-view tasks (features, PatchMatch) on the
executor (``lumimvs.executors``). With the serial executor the captures run one after another; with
Ray each capture's driver runs in a thread of its own, so that the tasks of all captures share the
cluster at once (the drivers only submit tasks, wait, fit the PCA and fuse). A rerun resumes every
capture where it stopped."""

from __future__ import annotations

from pathlib import Path

import click

from lumimvs.cli_types import OUT_DIR
from lumimvs.errors import LumimvsError
from lumimvs.evaluate.commands import executor_options
from lumimvs.features.registry import MethodChoice
from lumimvs.io.files import check_output_dir


def batch_outputs(captures, root: str | Path) -> list[tuple[Path, Path]]:
    """``(capture, ROOT/<capture name>)`` per capture; two captures of one name are refused."""
    root = check_output_dir(root)
    out, seen = [], {}
    for c in map(Path, captures):
        name = c.resolve().name
        if name in seen:
            raise LumimvsError(f"{c}: same folder name as {seen[name]}; both would write {root / name}")
        seen[name] = c
        out.append((c, root / name))
    return out


def run_batch(cfg, captures, root: str | Path, executor=None, overwrite: bool = False,
              progress: bool = True) -> list[Path]:
    """Reconstruct every capture (``pipeline.run`` with ``cfg``) into ``ROOT/<capture name>``; returns
    the ``points.ply`` paths. ``executor``: where the PatchMatch tasks run (default: ``current()``)."""
    from lumimvs import executors
    from lumimvs.pipeline import run

    jobs = batch_outputs(captures, root)
    ex = executor or executors.current()
    with executors.use(ex):
        if ex.name != "ray" or len(jobs) < 2:
            plys = []
            for i, (cap, rec) in enumerate(jobs):
                if progress:
                    click.echo(f"[{i + 1}/{len(jobs)}] {cap} -> {rec}", err=True)
                plys.append(run(cfg, cap, rec, overwrite=overwrite, progress=progress))
            return plys
        from concurrent.futures import ThreadPoolExecutor

        def one(job):
            cap, rec = job
            ply = run(cfg, cap, rec, overwrite=overwrite, progress=False)  # one bar per capture would interleave
            if progress:
                click.echo(f"done {cap} -> {rec}", err=True)
            return ply

        if progress:
            click.echo(f"{len(jobs)} captures at once on {ex.name}", err=True)
        with ThreadPoolExecutor(max_workers=len(jobs)) as pool:
            futures = [pool.submit(one, job) for job in jobs]
        errors = [f.exception() for f in futures if f.exception() is not None]
        if errors:  # every other capture has finished; the first failure is raised
            raise errors[0]
        return [f.result() for f in futures]


def register(cli: click.Group) -> None:
    cli.add_command(batch)


@click.command("batch")
@click.argument("captures", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", type=OUT_DIR, required=True, help="Root folder: one reconstruction per capture in OUT/<capture name>/.")
@click.option("--method", type=MethodChoice(), default="features", show_default=True, help="Feature method.")
@click.option("--model", default=None, help="Model folder (features method).")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True)
@click.option("--window-radius", type=click.IntRange(0, 32), default=None, help="PatchMatch window radius.")
@click.option("--iterations", type=click.IntRange(0, 1000), default=None, help="PatchMatch iterations.")
@click.option("--geom-iterations", type=click.IntRange(0, 1000), default=None, help="Iterations of the geometric pass.")
@click.option("--no-geom", is_flag=True, help="Skip the geometric-consistency pass.")
@click.option("--overwrite", is_flag=True, help="Recompute every stage (default: resume finished work).")
@executor_options
def batch(captures, out, method, model, device, window_radius, iterations, geom_iterations, no_geom, overwrite,
          executor, address, task_threads):
    """Reconstruct many captures: OUT/<capture name>/points.ply each, as `lumimvs reconstruct` would."""
    from lumimvs import executors
    from lumimvs.features.transform import FeatureConfig
    from lumimvs.mvs.patchmatch import PatchMatchConfig
    from lumimvs.pipeline import ReconstructConfig

    given = {"window_radius": window_radius, "num_iterations": iterations, "geom_num_iterations": geom_iterations}
    pm = {k: v for k, v in given.items() if v is not None}
    if no_geom:
        pm["geom_consistency"] = False
    cfg = ReconstructConfig(features=FeatureConfig(method=method, model=model, device=device),
                            patchmatch=PatchMatchConfig(**pm))
    batch_outputs(captures, out)  # refuse clashing names before starting anything
    with executors.get_executor(executor, address, task_threads) as ex:
        for ply in run_batch(cfg, captures, out, ex, overwrite=overwrite):
            click.echo(f"wrote {ply}")
