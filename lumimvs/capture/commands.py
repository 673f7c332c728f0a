"""CLI: ``lumimvs simulate`` and ``lumimvs capture check``."""

from __future__ import annotations

import json
from pathlib import Path

import click

from lumimvs.cli_types import OUT_DIR, SCALE, VIEWS


def register(cli: click.Group) -> None:
    cli.add_command(simulate)
    cli.add_command(capture)


@click.command()
@click.option("--scene", default=None, help="Built-in scene name or scene.json (default: glossy-blob). See --list-scenes.")
@click.option("--rig", "rig_spec", default="lightstage-paper", show_default=True, help="Rig preset or rig.json.")
@click.option("--model", default=None, help="Model folder whose patterns the 'model' set photographs.")
@click.option("--patterns", default=None, help="Comma-separated sets: model, fullon, faces, matrix "
              "(default: model,fullon,faces with --model, else fullon,faces).")
@click.option("--pattern-file", default=None, type=click.Path(dir_okay=False), help=".npy (m, LEDs) matrix for the 'matrix' set.")
@click.option("--views", type=VIEWS, default=None, help="Turntable views (default: the rig's, 24 for the presets).")
@click.option("--scale", type=SCALE, default=0.125, show_default=True, help="Camera resolution scale in (0, 1] (0.125 = 512x375).")
@click.option("--file-type", type=click.Choice(["png", "tiff"]), default="png", show_default=True)
@click.option("--bit-depth", type=click.Choice(["8", "16"]), default="16", show_default=True)
@click.option("--no-noise", is_flag=True, help="No camera noise.")
@click.option("--no-shadows", is_flag=True, help="No self-shadowing.")
@click.option("--exact-shadows", is_flag=True, help="One shadow ray per LED instead of per LED cell (slow).")
@click.option("--supersample", type=click.IntRange(1, 16), default=2, show_default=True, help="Sub-pixel rays per axis at object edges.")
@click.option("--supersample-all", is_flag=True,
              help="Supersample every object pixel, not only the edges (a pixel integrates its area; slower).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--renderer", type=click.Choice(["lumimvs", "mitsuba"]), default="lumimvs", show_default=True,
              help="Who renders the photos: our simulator, or Mitsuba 3 (an independent path tracer; "
              "pip install 'lumimvs[mitsuba]'). The ground truth is ours either way.")
@click.option("--spp", type=click.IntRange(min=1), default=64, show_default=True, help="Mitsuba: samples per pixel.")
@click.option("--max-depth", type=click.IntRange(min=2), default=8, show_default=True,
              help="Mitsuba: longest light path (2: direct light only).")
@click.option("--quick", is_flag=True, help="A small capture for fast checks: 4 views, 16 spp with Mitsuba, and "
              "1/32 scale with our renderer (1/8 with Mitsuba, whose pixels must stay square).")
@click.option("--out", type=OUT_DIR, default=None, help="Capture folder to write.")
@click.option("--overwrite", is_flag=True, help="Re-render every view (default: skip finished views).")
@click.option("--list-scenes", is_flag=True, help="List the built-in scenes and exit.")
def simulate(scene, rig_spec, model, patterns, pattern_file, views, scale, file_type, bit_depth, no_noise, no_shadows,
             exact_shadows, supersample, supersample_all, seed, renderer, spp, max_depth, quick, out, overwrite,
             list_scenes):
    """Photograph a scene in the virtual lightstage: a capture folder plus ground truth."""
    from lumimvs.capture.scenes import BUILTIN_SCENES, DEFAULT_SCENE
    from lumimvs.capture.simulate import SimulateConfig, run
    from lumimvs.errors import LumimvsError

    if list_scenes:
        for name, d in BUILTIN_SCENES.items():
            click.echo(f"{name:<24} {d['shape'].get('type', 'mesh'):<10} material {d['material']['type']}")
        return
    if out is None:
        raise LumimvsError("--out is required")
    if quick:  # options given on the command line win
        given = click.get_current_context().get_parameter_source
        views = views if given("views").name == "COMMANDLINE" else 4
        if given("scale").name != "COMMANDLINE":
            scale = 0.125 if renderer == "mitsuba" else 1 / 32
        if given("spp").name != "COMMANDLINE":
            spp = 16
    sets = tuple(patterns.split(",")) if patterns else (("model", "fullon", "faces") if model else ("fullon", "faces"))
    cfg = SimulateConfig(scene=scene or DEFAULT_SCENE, rig=rig_spec, scale=scale, views=views, patterns=sets, model=model,
                         pattern_file=pattern_file, file_type=file_type, bit_depth=int(bit_depth), noise=not no_noise,
                         shadows=not no_shadows, shadow_cell_mm=0.0 if exact_shadows else 80.0, supersample=supersample,
                         supersample_all=supersample_all, seed=seed, renderer=renderer, spp=spp, max_depth=max_depth)
    path = run(cfg, out, overwrite=overwrite)
    click.echo(f"wrote {path}")


@click.group()
def capture():
    """Inspect capture folders."""


@capture.command("check")
@click.argument("root", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def capture_check(root, as_json):
    """Read every photo of a capture and report missing, extra, malformed or saturated files."""
    from lumimvs.capture.format import check_capture

    rep = check_capture(root)
    if as_json:
        click.echo(json.dumps({"ok": rep.ok, "problems": rep.problems, "warnings": rep.warnings,
                               "saturated": rep.saturated, "photos_checked": rep.photos_checked}))
    else:
        click.echo(f"{root}: {rep.photos_checked} photos read, {len(rep.problems)} problem(s)")
        for p in rep.problems:
            click.echo(f"  problem: {p}")
        for w in rep.warnings:
            click.echo(f"  warning: {w}")
        if rep.saturated:
            total = sum(rep.saturated.values())
            worst = max(rep.saturated, key=rep.saturated.get)
            click.echo(f"  saturated pixels: {total} in {len(rep.saturated)} photo(s), most in {worst} ({rep.saturated[worst]})")
    if not rep.ok:
        raise click.exceptions.Exit(2)
