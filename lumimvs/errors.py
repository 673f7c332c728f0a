"""Errors that reach the user.

Every error raised for bad input names the file (when there is one), the field or item, and the
problem, so that the CLI can print it as one line and exit non-zero without a traceback.
"""

from __future__ import annotations

from pathlib import Path


class LumimvsError(Exception):
    """Base class of all user-facing errors (bad input, missing files, mismatched data)."""


class FormatError(LumimvsError):
    """A file or document does not follow its documented format.

    Args:
        source: the file (or a description such as ``"<rig dict>"``) the problem was found in.
        field: dotted path of the offending field (``"camera.K"``), or ``None`` for the whole file.
        problem: what is wrong, in words.
    """

    def __init__(self, source: str | Path | None, field: str | None, problem: str):
        self.source = str(source) if source is not None else None
        self.field = field
        self.problem = problem
        where = self.source or "<input>"
        if field:
            where += f": field '{field}'"
        super().__init__(f"{where}: {problem}")


class RigError(FormatError):
    """A rig description (``rig.json`` or an in-memory dict) is invalid."""
