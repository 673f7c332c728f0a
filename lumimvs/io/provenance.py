"""What an output folder was made from, so that a rerun never reuses results of other inputs.

Every stage's record (``features/config.json``, ``mvs/patchmatch.json``, ``reconstruct.json``,
``metrics.json``) holds a ``made_from`` object: the identity of its inputs (a capture, a DiLiGenT-MV
object folder, the model weights, a point cloud) next to the settings it was made with. A rerun
compares both with what it would be made from now and refuses (``check_rerun``) naming every
difference, unless ``--overwrite``.

A capture's identity is the SHA-256 of ``capture.json`` and of its ``rig.json``, plus a digest of
the size and modification time of every photo and mask it lists: cheap for any capture size (no
photo is read), and any rewrite of a photo changes it. Paths are recorded for the message only: a
capture moved elsewhere is still the same capture, one copied without its timestamps is not.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from pathlib import Path

from lumimvs.errors import LumimvsError
from lumimvs.io.files import settings_changes

#: What each identity key means, for the refusal's message.
_WHAT = {
    "capture_json_sha256": "capture.json",
    "rig_json_sha256": "its rig.json",
    "photos_sha256": "the photo files (sizes, modification times)",
    "photos": "the number of photo files",
    "files_sha256": "the files (sizes, modification times)",
    "files": "the number of files",
    "model_sha256": "the model weights",
    "points_sha256": "the point cloud",
}


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def stats_digest(root: Path, files: Iterable[Path]) -> str:
    """SHA-256 of each file's path relative to ``root``, size and modification time (``-`` if missing)."""
    h = hashlib.sha256()
    for f in files:
        try:
            st = f.stat()
            line = f"{f.relative_to(root)}\t{st.st_size}\t{st.st_mtime_ns}\n"
        except FileNotFoundError:
            line = f"{f.relative_to(root)}\t-\n"
        h.update(line.encode())
    return h.hexdigest()


def capture_identity(capture) -> dict:
    """The identity of a loaded ``Capture`` (module docstring)."""
    root = Path(capture.root)
    files = []
    for v in range(capture.num_views):
        files += [f for n in capture.photo_scale for f in capture.photo_files(v, n)]  # a photo's exposures: each file
        m = capture.mask_path(v)
        if m is not None:
            files.append(m)
    rig = root / capture.rig_file if capture.rig_file else None
    return {"path": str(root), "capture_json_sha256": file_sha256(root / "capture.json"),
            "rig_json_sha256": file_sha256(rig) if rig is not None and rig.is_file() else None,
            "photos_sha256": stats_digest(root, files), "photos": len(files)}


def folder_identity(folder: str | Path) -> dict:
    """The identity of a folder of input files (a DiLiGenT-MV object): every file below it, by
    relative path, size and modification time."""
    folder = Path(folder)
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    return {"path": str(folder), "files_sha256": stats_digest(folder, files), "files": len(files)}


def identity_changes(old: dict, new: dict, prefix: str = "") -> list[str]:
    """What differs between two ``made_from`` records, in words (paths are context, not identity)."""
    out = []
    for k in sorted(set(old) | set(new)):
        if k == "path":
            continue
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            sub = identity_changes(a, b, f"{prefix}{k}.")
            if sub:
                where = f" ({a.get('path')} -> {b.get('path')})" if a.get("path") != b.get("path") else ""
                out.append(f"{k}{where}: " + ", ".join(sub))
        elif a != b:
            out.append(f"{_WHAT.get(k, prefix + k)}: {_short(a)!r} -> {_short(b)!r}")
    return out


def _short(x):
    return x[:12] if isinstance(x, str) and len(x) == 64 else x  # a digest: its first 12 hex digits


def check_rerun(path: str | Path, old_made_from: dict | None, made_from: dict, old_settings: dict | None = None,
                settings: dict | None = None, ignore: tuple[str, ...] = (), later: dict | None = None,
                legacy_path: tuple[str | None, str] | None = None) -> None:
    """Refuse to reuse what ``path`` records unless it was made from ``made_from`` with ``settings``.

    ``old_made_from`` ``None``: a record written before lumimvs kept identities; it is accepted if
    ``legacy_path`` (the recorded input path, the current one) agree, or if none is given.
    ``ignore`` and ``later`` are those of ``lumimvs.io.files.settings_changes``.
    """
    parts = []
    if old_made_from is None:
        if legacy_path is not None and legacy_path[0] != legacy_path[1]:
            parts.append(f"made from {legacy_path[0]}, not {legacy_path[1]}")
    else:
        changes = identity_changes(json.loads(json.dumps(old_made_from)), json.loads(json.dumps(made_from)))
        if changes:
            parts.append("made from other inputs (" + "; ".join(changes) + ")")
    if settings is not None:
        changes = settings_changes(old_settings or {}, settings, ignore, later)
        if changes:
            parts.append(f"made with other settings ({', '.join(changes)})")
    if parts:
        raise LumimvsError(f"{path}: {'; '.join(parts)}; pass --overwrite to redo it or choose another output folder")
