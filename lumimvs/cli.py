"""The ``lumimvs`` command: a thin layer over the stage functions.

Errors in the user's input (``LumimvsError``) are printed as one line naming the file and the
problem, with exit status 2; nothing is written in that case.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click
import numpy as np

from lumimvs import __version__
from lumimvs.cli_config import field_cli
from lumimvs.cli_types import OUT_DIR, OUT_FILE, SCALE
from lumimvs.demo import DemoConfig
from lumimvs.errors import LumimvsError
from lumimvs.features.registry import MethodChoice


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="lumimvs")
def cli():
    """lumimvs: learned photometric features + multi-channel PatchMatch stereo for lightstages."""


# ---------------------------------------------------------------------- rig
@cli.group()
def rig():
    """Inspect, export and plot lightstage rigs (presets or rig.json)."""


_SPEC = click.argument("spec", metavar="PRESET|RIG.json")
_SCALE = click.option("--scale", type=SCALE, default=None,
                      help="Resample the camera image, in (0, 1] (0.125: 4096x3000 -> 512x375).")


@rig.command("show")
@_SPEC
@_SCALE
@click.option("--json", "as_json", is_flag=True, help="Print the full rig.json document instead of a summary.")
def rig_show(spec, scale, as_json):
    """Summarise a rig (a preset name or a rig.json path)."""
    from lumimvs.rig import load_rig

    r = load_rig(spec, scale)
    if as_json:
        click.echo(json.dumps(r.to_dict(), indent=2))
        return
    cam = r.camera
    lo, hi = r.working_volume
    rows = [
        ("name", r.name), ("fingerprint", r.fingerprint()),
        ("LEDs", f"{r.n_leds} ({type(r.leds.layout).__name__ if r.leds.layout else 'explicit'}), "
                 f"profile {r.leds.profile.kind}, intensity {r.leds.intensities.min():.4g}..{r.leds.intensities.max():.4g}"),
        ("camera", f"{cam.width} x {cam.height}, fx {cam.K[0, 0]:.1f}, centre {np.round(cam.center, 1).tolist()} mm"),
        ("turntable", f"{r.turntable.num_views} views"),
        ("working volume", f"{lo.tolist()} .. {hi.tolist()} mm"),
        ("radiometric scale", f"{r.radiometric_scale:g}"),
    ]
    for k, v in rows:
        click.echo(f"{k:>18}  {v}")


@rig.command("export")
@_SPEC
@_SCALE
@click.option("--out", type=OUT_FILE, required=True, help="rig.json to write.")
@click.option("--overwrite", is_flag=True, help="Replace an existing file.")
def rig_export(spec, scale, out, overwrite):
    """Write a rig as rig.json (e.g. a preset, to edit with your calibration)."""
    from lumimvs.io.files import check_writable
    from lumimvs.rig import load_rig

    check_writable(out, overwrite)
    load_rig(spec, scale).save(out)
    click.echo(f"wrote {out}")


@rig.command("plot")
@_SPEC
@click.option("--out", type=OUT_FILE, required=True, help="PNG to write.")
@click.option("--overwrite", is_flag=True, help="Replace an existing file.")
def rig_plot(spec, out, overwrite):
    """Draw the rig: LED box, camera frustum, working volume, and the LED cross layout."""
    from lumimvs.io.files import check_writable
    from lumimvs.rig import load_rig
    from lumimvs.rig.plot import plot_rig

    check_writable(out, overwrite)
    plot_rig(load_rig(spec), out)
    click.echo(f"wrote {out}")


# --------------------------------------------------------------------- demo
@cli.command()
@click.option("--out", type=OUT_DIR, default=Path("out/demo"), show_default=True,
              help="Folder for the capture, the reconstructions and report.md (reruns resume).")
@click.option("--scene", default="glossy-blob", show_default=True, help="Built-in scene (lumimvs simulate --list-scenes).")
@click.option("--scale", type=field_cli(DemoConfig, "scale")["type"], default=0.125, show_default=True,
              help="Camera scale in (0, 1] (0.125: 512 x 375).")
@click.option("--views", type=field_cli(DemoConfig, "views")["type"], default=None,
              help="Turntable views (default: the rig's, 24).")
@click.option("--method", "methods", multiple=True, type=MethodChoice(),
              help="Methods to run (repeatable; default features, fullon, albedo-normal).")
@click.option("--model", default="default", show_default=True, help="Model folder (default: the shipped model).")
@click.option("--overwrite", is_flag=True, help="Recompute everything (default: resume finished work).")
def demo(out, scene, scale, views, methods, model, overwrite):
    """Simulate a scene, reconstruct it with features / fullon / albedo-normal, evaluate, write OUT/report.md."""
    from lumimvs.demo import METHODS, run_demo

    run_demo(out, DemoConfig(scene=scene, scale=scale, views=views, methods=tuple(methods) or METHODS, model=model),
             overwrite=overwrite)


# ------------------------------------------------------- stage commands
# Each stage module with commands exposes register(cli); add one line per module here.
from lumimvs.batch import register as _register_batch  # noqa: E402
from lumimvs.capture.commands import register as _register_capture  # noqa: E402
from lumimvs.datasets.commands import register as _register_diligent  # noqa: E402
from lumimvs.evaluate.commands import register as _register_evaluate  # noqa: E402
from lumimvs.export.commands import register as _register_export  # noqa: E402
from lumimvs.features.commands import register as _register_features  # noqa: E402
from lumimvs.train.commands import register as _register_train  # noqa: E402
from lumimvs.view.commands import register as _register_view  # noqa: E402

for _register in (_register_capture, _register_features, _register_train, _register_evaluate, _register_diligent,
                  _register_export, _register_batch, _register_view):
    _register(cli)


def main(argv=None) -> int:
    from lumimvs.allocator import keep_freed_memory

    keep_freed_memory()
    try:
        rc = cli.main(args=argv, prog_name="lumimvs", standalone_mode=False)
    except LumimvsError as e:
        click.echo(f"error: {e}", err=True)
        return 2
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return 130
    except click.ClickException as e:
        e.show()
        return e.exit_code
    return rc if isinstance(rc, int) else 0  # click returns Exit's code here (standalone_mode=False)


if __name__ == "__main__":
    sys.exit(main())
