"""Atomic writes: a crash never leaves a half-written file that looks finished."""

from __future__ import annotations

import contextlib
import glob
import json
import os
import re
import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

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
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.{_owner()}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    except OSError as e:  # a place the checks before could not foresee (a read-only or virtual file system)
        raise LumimvsError(f"{path}: cannot be written ({e.strerror or e})") from None
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    _remove_orphans(path)


@contextlib.contextmanager
def atomic_folder(path: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; on success it replaces ``path`` (an existing
    ``path`` is refused without ``overwrite``, checked before anything is written), so an
    interrupted writer never leaves a folder that looks done."""
    path = Path(path)
    check_writable(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            os.replace(path, old / path.name)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _owner() -> str:
    """``host-pid`` of this process, so that a later write can tell a killed writer's temporary file."""
    return f"{re.sub(r'[^A-Za-z0-9_]', '_', socket.gethostname())}-{os.getpid()}"


def _remove_orphans(path: Path) -> None:
    """Delete temporary files for ``path`` left by writers on this host that were killed (SIGKILL
    skips the cleanup above); a live writer's file, or another host's on a shared folder, stays."""
    host = _owner().rsplit("-", 1)[0]
    pattern = re.compile(re.escape(f".{path.stem}.{host}-") + r"(\d+)\.[^.]+" + re.escape(f".tmp{path.suffix}"))
    for other in path.parent.glob(f".{glob.escape(path.stem)}.*.tmp{glob.escape(path.suffix)}"):
        m = pattern.fullmatch(other.name)
        if m and not _alive(int(m.group(1))):
            other.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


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


def load_npy(path: str | Path, ndim: int | None = None, mmap: bool = False):
    """A ``.npy`` array, or a ``LumimvsError`` naming the file when it is missing, truncated or not
    a plain numeric array (of ``ndim`` dimensions); ``mmap`` reads only the header and checks the size."""
    import numpy as np

    path = Path(path)
    try:
        a = np.load(path, allow_pickle=False, mmap_mode="r" if mmap else None)
    except FileNotFoundError:
        raise LumimvsError(f"{path}: missing; rerun with --overwrite to recompute it") from None
    except (OSError, ValueError, EOFError) as e:
        raise LumimvsError(f"{path}: unreadable or truncated ({e}); rerun with --overwrite to recompute it") from None
    if not np.issubdtype(a.dtype, np.number) or (ndim is not None and a.ndim != ndim):
        raise LumimvsError(f"{path}: expected a numeric array of {ndim} dimensions, got {a.dtype} {a.shape}")
    return a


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


def settings_changes(old: dict, new: dict, ignore: tuple[str, ...] = (), later: dict | None = None) -> list[str]:
    """``"key: old -> new"`` for every setting that differs: ``old`` (as read from JSON) against
    ``new`` (compared through JSON, so tuples equal lists); keys in ``ignore`` do not change the
    results; ``later``: settings added after such files were first written, with the value that a
    file without them was made with."""
    old = {**(later or {}), **old}
    new = json.loads(json.dumps(new))
    diff = sorted(k for k in set(old) | set(new) if k not in ignore and old.get(k) != new.get(k))
    return [f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in diff]


def check_same_settings(path: str | Path, old: dict, new: dict, ignore: tuple[str, ...] = (),
                        later: dict | None = None) -> None:
    """Refuse to resume work that ``path`` records as done with other settings (``settings_changes``)."""
    changes = settings_changes(old, new, ignore, later)
    if changes:
        raise LumimvsError(f"{path}: made with other settings ({', '.join(changes)}); pass --overwrite to redo it "
                           "or choose another output folder")


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """Refuse an output folder that cannot be one, before anything is computed: an existing file,
    a path through a file, or a place this process may not write. Returns ``path`` as a Path."""
    return _check_output(Path(path), option, folder=True)


def check_output_file(path: str | Path, option: str = "--out") -> Path:
    """``check_output_dir`` for an output file: refused if it is an existing folder, if a folder
    on its path is a file, or if it cannot be written."""
    return _check_output(Path(path), option, folder=False)


def _check_output(path: Path, option: str, folder: bool) -> Path:
    if folder and path.exists() and not path.is_dir():
        raise LumimvsError(f"{option} {path}: is an existing file, not a folder")
    if not folder and path.is_dir():
        raise LumimvsError(f"{option} {path}: is an existing folder, not a file")
    # the nearest existing ancestor must be a folder we may write in (everything below it is created)
    probe = path if (folder and path.is_dir()) else path.parent
    while not probe.exists() and not probe.is_symlink():
        probe = probe.parent
    if not probe.is_dir():
        raise LumimvsError(f"{option} {path}: {probe} is a file, not a folder")
    target = path if path.exists() else probe
    if not os.access(target, os.W_OK | (os.X_OK if target.is_dir() else 0)):
        raise LumimvsError(f"{option} {path}: {target} is not writable")
    return path
