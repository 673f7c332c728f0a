"""Data-parallel training under ``torchrun``: who this process is, its seed stream, the collectives
the trainer needs.

Every rank renders its own batches from its own seeded stream (``rank_entropy``: rank 0's is the
single-process stream, so a one-process run is unchanged); there is no ``DistributedSampler``
because the data is generated, not read. The network is wrapped in ``DistributedDataParallel``
per phase (gradients averaged over the ranks: the effective batch is ``world_size * k``); rank 0
writes the log, the checkpoints (holding every rank's generator states) and the model, and every
rank reads the checkpoint on resume. ``gloo`` on the CPU, ``nccl`` on CUDA.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from lumimvs.errors import LumimvsError

_RANK_TAG = 0xDD9  # marks a rank > 0's seed sequence, so it can collide with no single-process stream


def rank_entropy(seed: int, stream: int, rank: int) -> list[int]:
    """Seed words of rank ``rank``'s generators: ``[seed, stream]`` for rank 0 (a single-process run's),
    ``[seed, stream, tag, rank]`` for the others."""
    return [int(seed), int(stream)] if rank == 0 else [int(seed), int(stream), _RANK_TAG, int(rank)]


def seeded_generators(seed: int, stream: int, rank: int = 0) -> tuple[np.random.Generator, torch.Generator]:
    """``(numpy generator of the samples, torch generator of the measurement noise)`` of one rank."""
    words = rank_entropy(seed, stream, rank)
    noise_gen = torch.Generator(device="cpu")
    noise_gen.manual_seed(int(np.random.SeedSequence([*words, 1]).generate_state(1)[0]))
    return np.random.default_rng(words), noise_gen


@dataclass
class Dist:
    """This process's place in the job: ``world_size == 1`` is a plain single-process run (no process group)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None
    comm_device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world_size > 1

    def record(self, k: int) -> dict[str, Any]:
        """What the run config and the model card say about the job."""
        return {"world_size": self.world_size, "backend": self.backend, "effective_batch": self.world_size * int(k)}

    def device(self, resolved: torch.device) -> torch.device:
        """The device of this rank: under DDP, CUDA means ``cuda:LOCAL_RANK``."""
        if self.active and resolved.type == "cuda":
            return torch.device("cuda", self.local_rank)
        return resolved

    def sum(self, values: list[float]) -> list[float]:
        """``values`` summed over the ranks (float64); the values themselves in a single process."""
        if not self.active:
            return values
        t = torch.tensor(values, dtype=torch.float64, device=self.comm_device)
        torch.distributed.all_reduce(t)
        return t.tolist()

    def gather(self, obj: Any) -> list[Any] | None:
        """Every rank's ``obj`` on rank 0 (``None`` on the others); ``[obj]`` in a single process."""
        if not self.active:
            return [obj]
        out = [None] * self.world_size if self.is_main else None
        torch.distributed.gather_object(obj, out, dst=0)
        return out

    def barrier(self) -> None:
        if self.active:
            torch.distributed.barrier()

    def wrap(self, net: torch.nn.Module, phase: str) -> torch.nn.Module:
        """``net`` in ``DistributedDataParallel`` for one phase (the pre-training phases leave the other
        branch unused); ``net`` itself in a single process."""
        if not self.active:
            return net
        from torch.nn.parallel import DistributedDataParallel

        dev = next(net.parameters()).device
        return DistributedDataParallel(net, device_ids=[dev.index] if dev.type == "cuda" else None,
                                       find_unused_parameters=phase != "joint")

    def close(self) -> None:
        if self.active and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


SINGLE = Dist()


def init_from_env(device: str) -> Dist:
    """Join the ``torchrun`` job described by ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` (``LumimvsError``
    when they are not set); ``gloo`` unless the run is on CUDA (``device``: ``auto``, ``cpu``, ``cuda[:N]``)."""
    try:
        rank, world, local = (int(os.environ[k]) for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))
    except (KeyError, ValueError):
        raise LumimvsError("--ddp needs torchrun (RANK, WORLD_SIZE and LOCAL_RANK are not set): "
                           "torchrun --nproc-per-node N -m lumimvs.train ...") from None
    if world == 1:
        return SINGLE
    cuda = device.startswith("cuda") or (device == "auto" and torch.cuda.is_available())
    backend = "nccl" if cuda else "gloo"
    comm = torch.device("cpu")
    if cuda:
        if not torch.cuda.is_available():
            raise LumimvsError(f"device {device!r} requested but CUDA is not available (use --device cpu)")
        torch.cuda.set_device(local)
        comm = torch.device("cuda", local)
    if not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend)
    return Dist(rank=rank, world_size=world, local_rank=local, backend=backend, comm_device=comm)
