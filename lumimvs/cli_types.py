"""One validation layer for the command line: numeric options that are finite and in range, and
output paths that can be written, all checked while the options are parsed, before any work.

``click.FloatRange`` lets NaN through (every comparison with NaN is false) and accepts inf; the
types here refuse both. The same bounds serve config fields (``check_number``), so a
configuration built in Python is held to the rules of the options that build it on the command line.
"""

from __future__ import annotations

import math
from pathlib import Path

import click

from lumimvs.errors import LumimvsError


class FiniteFloat(click.FloatRange):
    """A finite float, optionally within ``[min, max]`` (``min_open`` / ``max_open``: exclusive)."""

    name = "float"

    def convert(self, value, param, ctx):
        x = click.FLOAT.convert(value, param, ctx)
        if not math.isfinite(x):
            self.fail(f"{value!r} is not a finite number.", param, ctx)
        return super().convert(x, param, ctx)


def finite(min: float | None = None, max: float | None = None, min_open: bool = False,
           max_open: bool = False) -> FiniteFloat:
    return FiniteFloat(min, max, min_open=min_open, max_open=max_open)


#: ``--scale``: a camera resampling factor in (0, 1] (0 or less is no image; above 1 is not a sensor's pixels).
SCALE = finite(0, 1, min_open=True)
#: A strictly positive finite number (thresholds, radii).
POSITIVE = finite(0, min_open=True)
#: A finite number >= 0.
NON_NEGATIVE = finite(0)
#: A share of something, in [0, 1].
SHARE = finite(0, 1)
#: Turntable views: at least two for any stereo; more than one per degree is no turntable this tool was made for.
MAX_VIEWS = 360
VIEWS = click.IntRange(2, MAX_VIEWS)
#: Pixels per network pass: at least one; 2^24 pixels is ~64 GB of activations per layer.
BATCH = click.IntRange(1, 1 << 24)
#: PCA channels kept.
PCA = click.IntRange(1, 1024)


class OutputPath(click.Path):
    """An output path checked before any work (``lumimvs.io.files.check_output_dir`` / ``check_output_file``):
    not an existing file where a folder is wanted (or the reverse), no file on its path, writable."""

    def __init__(self, folder: bool = True):
        super().__init__(path_type=Path, file_okay=not folder, dir_okay=folder)
        self.folder = folder

    def convert(self, value, param, ctx):
        from lumimvs.io.files import check_output_dir, check_output_file

        path = Path(value)
        option = param.opts[0] if param is not None and param.opts else "--out"
        try:
            (check_output_dir if self.folder else check_output_file)(path, option)
        except LumimvsError as e:
            self.fail(str(e).removeprefix(f"{option} "), param, ctx)
        return path


OUT_DIR = OutputPath(folder=True)
OUT_FILE = OutputPath(folder=False)


def check_number(owner: str, name: str, value, kind: click.ParamType, optional: bool = False) -> None:
    """``LumimvsError`` ``"owner: field 'name': ..."`` unless ``value`` passes ``kind`` (one of the
    types above): config fields follow the bounds of the options that set them."""
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise LumimvsError(f"{owner}: field '{name}': expected a number, got {value!r}")
    if isinstance(kind, click.IntRange) and not isinstance(value, int):
        raise LumimvsError(f"{owner}: field '{name}': expected an integer, got {value!r}")
    try:
        kind.convert(value, None, None)
    except click.BadParameter as e:
        raise LumimvsError(f"{owner}: field '{name}': {e.message}") from None
