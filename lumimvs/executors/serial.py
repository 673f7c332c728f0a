"""The serial executor: every task in this process, in the order submitted (a dependency is always
submitted before the tasks that need it), the first failure raised at once."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from tqdm import tqdm

from lumimvs.executors.base import Executor, Future, set_threads

_PENDING = object()


class SerialFuture(Future):
    def __init__(self, fn, args, kwargs):
        self.fn, self.args, self.kwargs = fn, args, kwargs
        self.result = _PENDING


class SerialExecutor(Executor):
    """Tasks run when gathered, in submission order; ``threads``: torch threads while they run."""

    name = "serial"

    def __init__(self, threads: int | None = None):
        self.threads = threads
        self._queue: list[SerialFuture] = []

    def submit(self, fn, *args, after: Sequence[Future] = (), gpu: bool = False, **kwargs) -> SerialFuture:
        f = SerialFuture(fn, args, kwargs)
        self._queue.append(f)
        return f

    def _run(self, f: SerialFuture) -> None:
        self._queue.remove(f)
        f.result = f.fn(*f.args, **f.kwargs)

    def gather(self, futures: Sequence[SerialFuture], desc: str = "tasks", progress: bool = True) -> list[Any]:
        wanted = set(map(id, futures))
        import torch

        before = torch.get_num_threads()
        set_threads(self.threads)
        try:
            with tqdm(total=len(futures), desc=desc, unit="task", disable=not progress) as bar:
                # everything submitted up to the last wanted task, in order (dependencies come first)
                last = max((i for i, f in enumerate(self._queue) if id(f) in wanted), default=-1)
                for f in list(self._queue[:last + 1]):
                    self._run(f)
                    if id(f) in wanted:
                        bar.update(1)
        finally:
            set_threads(before)
        return [f.result for f in futures]
