"""CLI: ``lumimvs export colmap`` and ``lumimvs export idr`` (``docs/exports.md``)."""

from __future__ import annotations

from pathlib import Path

import click


def register(cli: click.Group) -> None:
    cli.add_command(export)


@click.group()
def export():
    """Write a reconstruction or capture in other tools' formats (COLMAP, IDR / NeuS)."""


_CAPTURE = click.option("--capture", type=click.Path(path_type=Path), default=None,
                        help="The capture REC was made from (default: the one REC/reconstruct.json names).")
_OVERWRITE = click.option("--overwrite", is_flag=True, help="Replace an existing --out folder.")


@export.command("colmap")
@click.argument("rec", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Workspace folder to write.")
@_CAPTURE
@_OVERWRITE
def export_colmap_cmd(rec, out, capture, overwrite):
    """REC as a COLMAP dense workspace (images, sparse model, depth/normal maps, fused.ply), object frame."""
    from lumimvs.export.colmap_workspace import export_colmap

    click.echo(f"wrote {export_colmap(rec, out, capture=capture, overwrite=overwrite)}")
