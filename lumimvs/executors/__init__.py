"""Where per-view tasks run: in this process one after another (``serial``, the default) or on a
Ray cluster (``ray``, the optional extra ``lumimvs[ray]``).

An executor takes plain picklable task functions (module-level functions of paths and small
values, which read their inputs from files and write their outputs with atomic writes) with
``submit(fn, *args, after=..., gpu=...)``, and ``gather(futures)`` waits for them under a progress
bar over tasks. ``after``: futures whose task must have finished first (a dependency). Tasks must be
idempotent: Ray reruns a task whose worker or node was lost.

Code that takes an executor argument uses ``current()`` when given none: the executor of the
innermost ``use(executor)`` block, else a serial one; that is how ``lumimvs reconstruct --executor
ray`` reaches ``pipeline.patchmatch_views`` without every function in between passing it on.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from lumimvs.errors import LumimvsError
from lumimvs.executors.base import Executor, Future, set_threads

__all__ = ["EXECUTORS", "Executor", "Future", "current", "get_executor", "set_threads", "use"]

EXECUTORS = ("serial", "ray")


_CURRENT: list[Executor] = []


def current() -> Executor:
    """The executor of the innermost ``use`` block, else a new serial one."""
    if _CURRENT:
        return _CURRENT[-1]
    from lumimvs.executors.serial import SerialExecutor

    return SerialExecutor()


@contextlib.contextmanager
def use(executor: Executor) -> Iterator[Executor]:
    """Make ``executor`` what ``current()`` returns inside the block."""
    _CURRENT.append(executor)
    try:
        yield executor
    finally:
        _CURRENT.remove(executor)


def get_executor(name: str, address: str | None = None, threads: int | None = None) -> Executor:
    """``serial`` or ``ray`` (``address``: a running cluster's, ``auto`` for the one on this node; none:
    start a local one). ``threads``: per task (default: the process's for serial, 1 for Ray)."""
    if name == "serial":
        if address is not None:
            raise LumimvsError("--address: only with --executor ray")
        from lumimvs.executors.serial import SerialExecutor

        return SerialExecutor(threads)
    if name == "ray":
        from lumimvs.executors.ray_executor import RayExecutor

        return RayExecutor(address=address, threads=threads or 1)
    raise LumimvsError(f"--executor {name!r}: use one of {', '.join(EXECUTORS)}")
