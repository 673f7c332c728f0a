"""CLI: ``lumimvs view REC|CAPTURE`` (``docs/exports.md``, "lumimvs view")."""

from __future__ import annotations

import time
from pathlib import Path

import click

from lumimvs.cli_types import OUT_FILE, POSITIVE


def register(cli: click.Group) -> None:
    cli.add_command(view)


@click.command()
@click.argument("source", metavar="REC|CAPTURE", type=click.Path(path_type=Path))
@click.option("--save", type=OUT_FILE, default=None,
              help="Write a rerun recording (.rrd) instead of opening a viewer (open it with `rerun FILE.rrd`).")
@click.option("--overwrite", is_flag=True, help="Replace an existing --save file.")
@click.option("--capture", type=click.Path(path_type=Path), default=None,
              help="The capture REC was made from (default: the one REC/reconstruct.json names).")
@click.option("--tau", type=POSITIVE, default=1.0, show_default=True,
              help="Error colour scale, mm: green 0, yellow tau, red >= 2 tau (with ground truth).")
@click.option("--web", is_flag=True, help="Serve rerun's web viewer instead of opening its native window.")
@click.option("--port", type=click.IntRange(1, 65535), default=9090, show_default=True, help="Web viewer port (--web).")
def view(source, save, overwrite, capture, tau, web, port):
    """Look at a reconstruction or capture in the rerun viewer: cameras, photos, features, maps, cloud, mesh."""
    from lumimvs.errors import LumimvsError
    from lumimvs.view.record import require_rerun, save_recording, show
    from lumimvs.view.scene import load_scene

    if save is not None:
        from lumimvs.io.files import check_writable

        check_writable(save, overwrite)  # before the (slow) reading of the source
    elif overwrite:
        raise LumimvsError("--overwrite applies to --save FILE only")
    require_rerun()
    scene = load_scene(source, capture=capture, tau=tau)
    if save is not None:
        out = save_recording(scene, save, overwrite=overwrite)
        n = 0 if scene.points is None else len(scene.points.xyz)
        click.echo(f"wrote {out} ({len(scene.views)} cameras, {n} points)")
        return
    url = show(scene, web=web, port=port)
    if url is None:
        return
    click.echo(f"serving the web viewer at {url} (Ctrl-C to stop)")
    try:
        while True:
            time.sleep(1)
    except KeyboardInterrupt:
        pass
