"""The run folder every training task shares: its paths, the resume / overwrite rules, the saved
configuration and the check that a resume continues the same run.

::

    RUN/config.json           the resolved configuration and what the task fingerprints (rig, dataset)
    RUN/log.jsonl             one record every log_every steps
    RUN/checkpoints/last.pt   full state (lumimvs.train.checkpoint)
    RUN/model/                the final model with its card
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.files import OutputExistsError, write_text_atomic

CONFIG_FILE = "config.json"
LOG_FILE = "log.jsonl"
CHECKPOINT_FILE = "checkpoints/last.pt"
MODEL_DIR = "model"


class ConfigMismatchError(LumimvsError):
    """``--resume`` with a configuration other than the run's."""


def run_paths(out_dir: Path, resume: bool, overwrite: bool) -> tuple[Path, Path, Path, Path]:
    """``(config, log, checkpoint, model)`` paths of the run folder ``out_dir``, after the rules every
    trainer follows: ``resume`` xor ``overwrite``; a run there needs one of them; resume needs a run."""
    paths = (out_dir / CONFIG_FILE, out_dir / LOG_FILE, out_dir / CHECKPOINT_FILE, out_dir / MODEL_DIR)
    if resume and overwrite:
        raise LumimvsError("give either resume or overwrite, not both")
    if resume and not paths[0].is_file():
        raise FormatError(paths[0], None, "no such file: nothing to resume (not a training run folder?)")
    if any(p.exists() for p in paths) and not (resume or overwrite):
        raise OutputExistsError(f"{out_dir}: holds a training run; pass --resume to continue it or --overwrite to start over")
    return paths


def clear_run(paths: tuple[Path, Path, Path, Path]) -> None:
    """Delete a run's config, log, checkpoints and model (``overwrite``)."""
    cfg_path, log_path, ckpt_path, model_dir = paths
    for p in (cfg_path, log_path):
        p.unlink(missing_ok=True)
    for d in (ckpt_path.parent, model_dir):
        if d.exists():
            shutil.rmtree(d)


def read_config_doc(path: Path, fmt: str) -> dict[str, Any]:
    """The ``config.json`` document at ``path``; ``FormatError`` unless it is a ``fmt`` document with a
    ``config`` object."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(path, None, f"cannot be read as JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != fmt or not isinstance(doc.get("config"), dict):
        raise FormatError(path, "format", f"expected a {fmt!r} document with a 'config' object")
    return doc


def check_same_config(path: Path, saved: dict[str, Any], now: dict[str, Any], what: str = "configuration", *,
                      ignore: tuple[str, ...] = (), defaults: dict[str, Any] | None = None) -> None:
    """``ConfigMismatchError`` naming up to four fields unless ``saved`` and ``now`` agree on every field
    but ``ignore``; a field missing from either reads as its value in ``defaults`` (fields added
    after the run was saved)."""
    defaults = defaults or {}
    a = {k: v for k, v in {**defaults, **saved}.items() if k not in ignore}
    b = {k: v for k, v in {**defaults, **now}.items() if k not in ignore}
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if diff:
        details = "; ".join(f"{k}: {a.get(k)!r} in the run, {b.get(k)!r} now" for k in diff[:4])
        raise ConfigMismatchError(f"{path}: cannot resume with a different {what} ({details}); "
                                  "start a new run (another --out) or pass the run's settings")


def trim_log(log_path: Path, step: int, resume: bool) -> None:
    """On resume, drop the log records past the checkpoint's step (they will be written again)."""
    if resume and log_path.exists():
        keep = []
        for line in log_path.read_text().splitlines():
            try:
                if json.loads(line).get("step", 0) <= step:
                    keep.append(line)
            except json.JSONDecodeError:
                break  # a torn last line
        write_text_atomic(log_path, "".join(line + "\n" for line in keep))
    elif not log_path.exists():
        log_path.write_text("")
