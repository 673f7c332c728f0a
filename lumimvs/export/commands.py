"""CLI: ``lumimvs export colmap`` and ``lumimvs export idr`` (``docs/exports.md``)."""

from __future__ import annotations

from pathlib import Path

import click

from lumimvs.cli_types import OUT_DIR


def register(cli: click.Group) -> None:
    from lumimvs.mesh.commands import mesh

    cli.add_command(export)
    cli.add_command(mesh)


@click.group()
def export():
    """Write a reconstruction or capture in other tools' formats (COLMAP, IDR / NeuS)."""


_CAPTURE = click.option("--capture", type=click.Path(path_type=Path), default=None,
                        help="The capture REC was made from (default: the one REC/reconstruct.json names).")
_OVERWRITE = click.option("--overwrite", is_flag=True, help="Replace an existing --out folder.")


@export.command("colmap")
@click.argument("rec", type=click.Path(path_type=Path))
@click.option("--out", type=OUT_DIR, required=True, help="Workspace folder to write.")
@_CAPTURE
@_OVERWRITE
def export_colmap_cmd(rec, out, capture, overwrite):
    """REC as a COLMAP dense workspace (images, sparse model, depth/normal maps, fused.ply), object frame."""
    from lumimvs.export.colmap_workspace import export_colmap

    click.echo(f"wrote {export_colmap(rec, out, capture=capture, overwrite=overwrite)}")


@export.command("idr")
@click.argument("source", metavar="REC|CAPTURE", type=click.Path(path_type=Path))
@click.option("--out", type=OUT_DIR, required=True, help="Folder to write.")
@click.option("--normals", type=click.Choice(["auto", "mvs", "photometric-stereo", "none"]), default="auto", show_default=True,
              help="Normal maps: the reconstruction's (mvs), per-pixel photometric stereo from the face photos, or none; "
                   "auto: mvs for a reconstruction, photometric stereo for a capture with face photos.")
@_CAPTURE
@_OVERWRITE
def export_idr_cmd(source, out, normals, capture, overwrite):
    """A capture or reconstruction for IDR / NeuS / SuperNormal / RNb-NeuS: cameras.npz, image/, mask/, normals."""
    from lumimvs.export.idr import export_idr

    click.echo(f"wrote {export_idr(source, out, capture=capture, overwrite=overwrite, normals=normals)}")
