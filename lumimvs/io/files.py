"""Atomic writes: a crash never leaves a half-written file that looks finished."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator

from lumimvs.errors import LumimvsError


class OutputExistsError(LumimvsError):
    """An output exists and ``overwrite`` was not given."""


def check_writable(path: str | Path, overwrite: bool) -> Path:
    """Return ``path`` as a Path; raise if it exists and ``overwrite`` is False."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path}: exists; pass --overwrite to replace it")
    return path


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path in the destination folder; rename it onto ``path`` on success.

    The temporary file keeps the destination's suffix so that libraries that pick a format by
    extension (numpy, Pillow) write the right thing.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text_atomic(path: str | Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json_atomic(path: str | Path, obj: Any) -> Path:
    return write_text_atomic(path, json.dumps(obj, indent=2) + "\n")


def read_json_document(path: str | Path, fmt: str, version: int, missing_hint: str = "") -> dict:
    """Read a lumimvs JSON document and check its ``format`` and ``version`` fields.

    Raises ``FormatError`` naming the file for a missing file, invalid JSON, or another format.
    """
    from lumimvs.errors import FormatError

    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, f"no such file{f' ({missing_hint})' if missing_hint else ''}")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(path, None, f"not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != fmt:
        raise FormatError(path, "format", f"expected {fmt!r}")
    if doc.get("version") != version:
        raise FormatError(path, "version", f"unsupported version {doc.get('version')!r} (this lumimvs reads {version})")
    return doc


def check_same_settings(path: str | Path, old: dict, new: dict, ignore: tuple[str, ...] = (),
                        later: dict | None = None) -> None:
    """Refuse to resume work that ``path`` records as done with other settings: ``old`` (as read
    from JSON) against ``new`` (compared through JSON, so tuples equal lists); keys in ``ignore``
    do not change the results. ``later``: settings added after such files were first written,
    with the value that a file without them was made with."""
    old = {**(later or {}), **old}
    new = json.loads(json.dumps(new))
    diff = sorted(k for k in set(old) | set(new) if k not in ignore and old.get(k) != new.get(k))
    if diff:
        changes = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in diff)
        raise LumimvsError(f"{path}: made with other settings ({changes}); pass --overwrite to redo it "
                           "or choose another output folder")
