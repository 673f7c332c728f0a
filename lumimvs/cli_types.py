"""One validation layer for the command line: numeric options that are finite and in range, and
output paths that can be written, all checked while the options are parsed, before any work.

``click.FloatRange`` lets NaN through (every comparison with NaN is false) and accepts inf; the
types here refuse both. A config field states its bounds once, as one of these types in its
metadata (``bounded``): the generated option (``lumimvs.cli_config``) is of that type, and the
config's own checks (``cli_config.check_bounds``, ``check_number``) hold a configuration built in
Python to the same rule.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from pathlib import Path
from typing import Any

import click

from lumimvs.errors import FormatError, LumimvsError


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
#: An integer >= 0 (step counts, seeds); one >= 1 (sizes, intervals, thread counts).
NON_NEGATIVE_INT = click.IntRange(min=0)
POSITIVE_INT = click.IntRange(min=1)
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


def bounded(default: Any, kind: click.ParamType, **cli: Any) -> Any:
    """A dataclass field with ``default`` whose values are those ``kind`` accepts (a range above, an
    ``IntRange`` or a ``click.Choice``): its option's type, and the rule of its config's checks.
    ``cli``: more ``click.option`` arguments of ``lumimvs.cli_config.ConfigOptions``."""
    return dataclasses.field(default=default, metadata={"cli": {"type": kind, **cli}})


class BoundError(FormatError, ValueError):
    """A config field's value outside its bounds: ``"owner: field 'name': <value> is not ..."``."""


def check_number(owner: str, name: str, value, kind: click.ParamType, optional: bool = False) -> None:
    """``BoundError`` ``"owner: field 'name': ..."`` unless ``value`` passes ``kind`` (a number range
    or a choice): config fields follow the bounds of the options that set them."""
    if value is None and optional:
        return
    if isinstance(kind, click.Choice):
        if not isinstance(value, str):
            raise BoundError(owner, name, f"expected one of {', '.join(map(repr, kind.choices))}, got {value!r}")
    elif isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise BoundError(owner, name, f"expected a number, got {value!r}")
    elif isinstance(kind, click.IntRange) and not isinstance(value, numbers.Integral):
        raise BoundError(owner, name, f"expected an integer, got {value!r}")
    try:
        kind.convert(value, None, None)
    except click.BadParameter as e:
        raise BoundError(owner, name, e.message) from None
