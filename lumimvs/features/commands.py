"""CLI: ``lumimvs features``."""

from __future__ import annotations

import json
from pathlib import Path

import click

from lumimvs.cli_types import BATCH, NON_NEGATIVE, OUT_DIR, PCA
from lumimvs.features.registry import MethodChoice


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


@click.command()
@click.argument("capture", type=click.Path(path_type=Path))
@click.option("--out", type=OUT_DIR, required=True, help="Reconstruction folder (features/ goes inside).")
@click.option("--method", type=MethodChoice(), default="features", show_default=True,
              help="Feature method (lumimvs.features.registry).")
@click.option("--model", default=None, help="Model folder (features method).")
@click.option("--pca", "pca_components", type=PCA, default=4, show_default=True, help="PCA channels kept.")
@click.option("--measurement-blur", type=MEASUREMENT_BLUR, default=0.0, show_default=True, metavar="PX|auto",
              help=BLUR_HELP)
@click.option("--batch", type=BATCH, default=16384, show_default=True, help="Pixels per network pass.")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True)
@click.option("--mask-saturated", is_flag=True, help="Leave saturated pixels (a PNG photo at its maximum) out of the "
              "object masks (default: keep them; they are counted in features/config.json either way).")
@click.option("--overwrite", is_flag=True, help="Recompute even if the feature maps exist (a rerun refuses maps made "
              "from another capture, model or settings without it).")
def features(capture, out, method, model, pca_components, measurement_blur, batch, device, mask_saturated, overwrite):
    """Turn a capture into per-view feature maps (learned transform + PCA, or a baseline image)."""
    from lumimvs.features.transform import FeatureConfig, run

    path = run(FeatureConfig(method=method, model=model, pca_components=pca_components, batch=batch, device=device,
                             measurement_blur=measurement_blur, mask_saturated=mask_saturated), capture, out, overwrite=overwrite)
    sat = json.loads((path / "config.json").read_text()).get("saturated_pixels", {})
    if sat.get("total"):
        click.echo(f"note: {sat['total']} saturated object pixels "
                   f"({'left out of the masks' if sat.get('masked_out') else 'kept; --mask-saturated leaves them out'})",
                   err=True)
    click.echo(f"wrote {path}")
