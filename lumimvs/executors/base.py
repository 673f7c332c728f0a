"""The executor interface (``lumimvs.executors``) and the per-task thread setting."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any


class Future:
    """A submitted task; ``Executor.gather`` turns it into its result."""


class Executor:
    """Runs task functions; see the module docstring."""

    name: str = ""
    threads: int | None = None
    """Threads per task (torch, and numba through it); ``None``: the process's setting, untouched."""

    def submit(self, fn: Callable, *args, after: Sequence[Future] = (), gpu: bool = False, **kwargs) -> Future:
        raise NotImplementedError

    def gather(self, futures: Sequence[Future], desc: str = "tasks", progress: bool = True) -> list[Any]:
        """The results of ``futures``, in their order, once all have finished; raises a failed task's error."""
        raise NotImplementedError

    def close(self) -> None:
        """Release what the executor started (a local Ray cluster)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def set_threads(threads: int | None) -> None:
    """``torch.set_num_threads(threads)`` (numba's kernels follow torch's count); ``None``: unchanged."""
    if threads is None:
        return
    import torch

    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
