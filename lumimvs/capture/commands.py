"""CLI: ``lumimvs simulate`` and ``lumimvs capture check``.

``simulate``'s options of ``SimulateConfig`` fields are generated (``lumimvs.cli_config``): a field
added with a docstring is an option, its docstring the help."""

from __future__ import annotations

import json
from pathlib import Path

import click

from lumimvs.capture.simulate import SimulateConfig
from lumimvs.cli_config import ConfigOptions, build, field_cli, field_docs, help_text
from lumimvs.cli_types import OUT_DIR


def register(cli: click.Group) -> None:
    cli.add_command(simulate)
    cli.add_command(capture)


#: Help, metavars and types of ``SimulateConfig``'s options beyond its fields' own (``bit_depth``: a
#: string, made an int in the command).
SIMULATE_NAMES = {
    "scene": {"help": help_text(field_docs(SimulateConfig)["scene"]) + " See --list-scenes."},
    "rig": {"metavar": "PRESET|RIG.json"},
    "pattern_file": {"type": click.Path(dir_okay=False)},
    "bit_depth": {"type": click.Choice(["8", "16"])},
    "full_well": {"metavar": "E"},
    "read_noise": {"metavar": "E"},
    "shadow_cell_mm": {"metavar": "MM"},
}
#: ``simulate``'s options of ``SimulateConfig`` fields; ``patterns`` (a comma-separated list whose
#: default follows --model) and the renderer's (which --quick changes) are written out below.
SIMULATE = ConfigOptions(SimulateConfig, exclude=("patterns", "renderer", "spp", "max_depth"),
                         overrides=SIMULATE_NAMES)


@click.command()
@SIMULATE
@click.option("--patterns", default=None, help="Comma-separated sets: model, fullon, faces, matrix "
              "(default: model,fullon,faces with --model, else fullon,faces).")
@click.option("--exact-shadows", is_flag=True, help="One shadow ray per LED instead of per LED cell (slow; "
              "--shadow-cell-mm 0).")
@click.option("--renderer", type=click.Choice(["lumimvs", "mitsuba"]), default="lumimvs", show_default=True,
              help="Who renders the photos: our simulator, or Mitsuba 3 (an independent path tracer; "
              "pip install 'lumimvs[mitsuba]'). The ground truth is ours either way.")
@click.option("--spp", type=field_cli(SimulateConfig, "spp")["type"], default=64, show_default=True,
              help="Mitsuba: samples per pixel.")
@click.option("--max-depth", type=field_cli(SimulateConfig, "max_depth")["type"], default=8, show_default=True,
              help="Mitsuba: longest light path (2: direct light only).")
@click.option("--quick", is_flag=True, help="A small capture for fast checks: 4 views, 16 spp with Mitsuba, and "
              "1/32 scale with our renderer (1/8 with Mitsuba, whose pixels must stay square).")
@click.option("--out", type=OUT_DIR, default=None, help="Capture folder to write.")
@click.option("--overwrite", is_flag=True, help="Re-render every view (default: skip finished views).")
@click.option("--list-scenes", is_flag=True, help="List the built-in scenes and exit.")
def simulate(patterns, exact_shadows, renderer, spp, max_depth, quick, out, overwrite, list_scenes, **params):
    """Photograph a scene in the virtual lightstage: a capture folder plus ground truth."""
    from lumimvs.capture.scenes import BUILTIN_SCENES
    from lumimvs.capture.simulate import run
    from lumimvs.errors import LumimvsError

    if list_scenes:
        for name, d in BUILTIN_SCENES.items():
            click.echo(f"{name:<24} {d['shape'].get('type', 'mesh'):<10} material {d['material']['type']}")
        return
    if out is None:
        raise LumimvsError("--out is required")
    fields = SIMULATE.take(params)
    if quick:  # options given on the command line win
        fields.setdefault("views", 4)
        fields.setdefault("scale", 0.125 if renderer == "mitsuba" else 1 / 32)
        if click.get_current_context().get_parameter_source("spp").name != "COMMANDLINE":
            spp = 16
    cfg = build(SimulateConfig, {**fields, **_derived(fields, patterns, exact_shadows),
                                 "renderer": renderer, "spp": spp, "max_depth": max_depth})
    path = run(cfg, out, overwrite=overwrite)
    click.echo(f"wrote {path}")


def _derived(fields: dict, patterns: str | None, exact_shadows: bool) -> dict:
    """The ``SimulateConfig`` values of the options that are no field: the pattern sets (``--patterns``,
    default by ``--model``), ``shadow_cell_mm`` of ``--exact-shadows``, ``bit_depth`` as a number."""
    out = {"patterns": tuple(patterns.split(",")) if patterns else
           (("model", "fullon", "faces") if fields.get("model") else ("fullon", "faces"))}
    if exact_shadows:
        if "shadow_cell_mm" in fields:
            raise click.UsageError("give either --exact-shadows or --shadow-cell-mm, not both")
        out["shadow_cell_mm"] = 0.0
    if "bit_depth" in fields:
        out["bit_depth"] = int(fields["bit_depth"])
    return out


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
