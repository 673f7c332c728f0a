"""The training checkpoint file: magic line, sha256 of the payload, then a ``torch.save`` payload.

Truncation and corruption are caught before unpickling; the file is replaced atomically, so a
crash while writing leaves the previous checkpoint. The format is shared by every training task
and by ``lumimvs.adapt`` (version 1 since the first runs: a distributed run adds ``world_size``
and ``rank_states``, which older readers ignore).
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path
from typing import Any

import torch

from lumimvs.errors import FormatError
from lumimvs.io.files import atomic_path

CHECKPOINT_FORMAT = "lumimvs.checkpoint"
CHECKPOINT_VERSION = 1
_CKPT_MAGIC = b"LUMIMVS-CKPT-1\n"
REQUIRED_KEYS = ("config", "step", "phase", "model", "numpy_rng", "noise_rng")


class CheckpointError(FormatError):
    """A checkpoint file is missing, truncated, corrupted or of another format."""


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` atomically as magic + sha256 + ``torch.save`` payload."""
    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    digest = hashlib.sha256(payload).hexdigest().encode()
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(_CKPT_MAGIC + digest + b"\n")
        f.write(payload)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint written by ``save_checkpoint``; ``CheckpointError`` naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, None, "no such file")
    data = path.read_bytes()
    head = len(_CKPT_MAGIC) + 65
    if len(data) < head or not data.startswith(_CKPT_MAGIC):
        raise CheckpointError(path, None, "not a lumimvs checkpoint (bad header; truncated or another file?)")
    digest, payload = data[len(_CKPT_MAGIC):head - 1], data[head:]
    if hashlib.sha256(payload).hexdigest().encode() != digest:
        raise CheckpointError(path, None, "checksum mismatch: the file is truncated or corrupted")
    try:
        state = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many types for bad payloads
        raise CheckpointError(path, None, f"cannot be read ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(path, "format", f"expected {CHECKPOINT_FORMAT!r}")
    if state.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(path, "version", f"unsupported version {state.get('version')!r}")
    for key in REQUIRED_KEYS:
        if key not in state:
            raise CheckpointError(path, key, "missing")
    return state
