"""CLI: ``lumimvs mesh REC``."""

from __future__ import annotations

import json
from pathlib import Path

import click

from lumimvs.cli_types import POSITIVE


@click.command()
@click.argument("rec", type=click.Path(path_type=Path))
@click.option("--depth", type=click.IntRange(1, 14), default=9, show_default=True, help="Poisson octree depth.")
@click.option("--trim", type=click.FloatRange(0, 1, max_open=True), default=0.05, show_default=True,
              help="Remove the vertices below this quantile of the Poisson density (surface far from any point).")
@click.option("--evaluate", "capture", type=click.Path(path_type=Path), default=None,
              help="Also evaluate the mesh against this simulated capture's ground truth (REC/mesh_metrics.json).")
@click.option("--tau", "taus", type=POSITIVE, multiple=True, help="Distance threshold(s) for --evaluate, mm (default 0.5).")
@click.option("--overwrite", is_flag=True, help="Replace an existing REC/mesh.ply.")
def mesh(rec, depth, trim, capture, taus, overwrite):
    """Screened-Poisson surface of REC/points.ply (object frame, mm): writes REC/mesh.ply."""
    from lumimvs.errors import FormatError, LumimvsError
    from lumimvs.io.files import check_writable, write_json_atomic
    from lumimvs.io.ply import read_points_ply
    from lumimvs.mesh.poisson import poisson_mesh, write_mesh_ply

    if not rec.is_dir():
        raise LumimvsError(f"{rec}: no such reconstruction folder")
    out = check_writable(rec / "mesh.ply", overwrite)
    xyz, nrm = read_points_ply(rec / "points.ply")
    if nrm is None:
        raise FormatError(rec / "points.ply", "element vertex", "has no normals (nx, ny, nz); Poisson needs oriented points")
    if capture is not None and not (Path(capture) / "gt").is_dir():
        raise FormatError(Path(capture) / "gt", None, "no such folder (only simulated captures have ground truth)")
    V, F = poisson_mesh(xyz, nrm, depth=depth, trim=trim)
    write_mesh_ply(out, V, F)
    click.echo(f"wrote {out} ({len(V)} vertices, {len(F)} faces)")
    if capture is not None:
        from lumimvs.evaluate.mesh_metrics import evaluate_mesh_against_capture

        tl = list(taus) or [0.5]
        m = evaluate_mesh_against_capture(out, capture, tl)
        write_json_atomic(rec / "mesh_metrics.json", m)
        for i, t in enumerate(tl):
            click.echo(f"tau {t:g} mm: accuracy {100 * m['accuracy'][i]:.1f} %  completeness {100 * m['completeness'][i]:.1f} %  "
                       f"F {100 * m['fscore'][i]:.1f} %")
        click.echo(f"chamfer {m['chamfer']:.3f} mm; " + json.dumps({"chamfer": m["chamfer"], "fscore": m["fscore"][0], "tau": tl[0]}))
