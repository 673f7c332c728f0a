"""CLI: ``lumimvs features``; its options are generated from ``FeatureConfig`` (``lumimvs.cli_config``):
a field added with a docstring is an option, its docstring the help."""

from __future__ import annotations

import json
from pathlib import Path

import click

from lumimvs.cli_config import ConfigOptions, build
from lumimvs.cli_types import NON_NEGATIVE, OUT_DIR
from lumimvs.features.registry import MethodChoice
from lumimvs.features.transform import FeatureConfig


def register(cli: click.Group) -> None:
    cli.add_command(features)


class BlurParam(click.ParamType):
    """``--measurement-blur``: a finite number of pixels >= 0, or ``auto``."""

    name = "px|auto"

    def convert(self, value, param, ctx):
        if isinstance(value, str) and value.strip().lower() == "auto":
            return "auto"
        return NON_NEGATIVE.convert(value, param, ctx)


MEASUREMENT_BLUR = BlurParam()
#: The help of ``--measurement-blur`` (``features`` and ``reconstruct``).
BLUR_HELP = ("Smooth the measurements over the object by a Gaussian of PX pixels before the network, or 'auto': "
             "1 px when the capture's pixel-to-pixel noise is above a threshold (photos noisier than a well-exposed "
             "camera's; features/config.json records the noise found).")


#: Types and names of ``FeatureConfig``'s options beyond its fields' own (``features``; ``reconstruct``
#: too): the registry's methods, a blur that may be ``auto``, the device names offered here (the config
#: takes any torch device), and the names older than the generated ones.
FEATURE_NAMES = {
    "method": {"type": MethodChoice()},
    "pca_components": {"aliases": ["--pca"]},
    "device": {"type": click.Choice(["auto", "cpu", "cuda"])},
    "measurement_noise": {"metavar": "SIGMA"},
    "measurement_blur": {"type": MEASUREMENT_BLUR, "metavar": "PX|auto", "help": BLUR_HELP},
}
#: ``lumimvs features``'s options: every ``FeatureConfig`` field.
FEATURES = ConfigOptions(FeatureConfig, overrides=FEATURE_NAMES)


@click.command()
@click.argument("capture", type=click.Path(path_type=Path))
@click.option("--out", type=OUT_DIR, required=True, help="Reconstruction folder (features/ goes inside).")
@FEATURES
@click.option("--overwrite", is_flag=True, help="Recompute even if the feature maps exist (a rerun refuses maps made "
              "from another capture, model or settings without it).")
def features(capture, out, overwrite, **params):
    """Turn a capture into per-view feature maps (learned transform + PCA, or a baseline image)."""
    from lumimvs.features.transform import run

    path = run(build(FeatureConfig, FEATURES.take(params)), capture, out, overwrite=overwrite)
    sat = json.loads((path / "config.json").read_text()).get("saturated_pixels", {})
    if sat.get("total"):
        click.echo(f"note: {sat['total']} saturated object pixels "
                   f"({'left out of the masks' if sat.get('masked_out') else 'kept; --mask-saturated leaves them out'})",
                   err=True)
    click.echo(f"wrote {path}")
