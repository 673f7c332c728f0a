"""CLI: ``lumimvs features``."""

from __future__ import annotations

from pathlib import Path

import click


def register(cli: click.Group) -> None:
    cli.add_command(features)


@click.command()
@click.argument("capture", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Reconstruction folder (features/ goes inside).")
@click.option("--method", type=click.Choice(["features", "fullon", "albedo-normal", "oracle"]), default="features", show_default=True)
@click.option("--model", default=None, help="Model folder (features method).")
@click.option("--pca", "pca_components", type=int, default=4, show_default=True, help="PCA channels kept.")
@click.option("--batch", type=int, default=16384, show_default=True, help="Pixels per network pass.")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True)
@click.option("--overwrite", is_flag=True, help="Recompute even if the feature maps exist.")
def features(capture, out, method, model, pca_components, batch, device, overwrite):
    """Turn a capture into per-view feature maps (learned transform + PCA, or a baseline image)."""
    from lumimvs.features.transform import FeatureConfig, run

    path = run(FeatureConfig(method=method, model=model, pca_components=pca_components, batch=batch, device=device),
               capture, out, overwrite=overwrite)
    click.echo(f"wrote {path}")
