"""The Ray executor: each task a Ray task with ``num_cpus`` = threads per task and ``num_gpus=1``
for a CUDA task; a dependency is passed as an argument, so Ray starts a task once the tasks it needs
have finished. Ray reruns a task whose worker died or whose node was lost (the tasks are
idempotent: atomic writes, skipped when their outputs exist); a task that raises is not rerun, the
others run to the end and ``gather`` then raises the first error."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

from tqdm import tqdm

from lumimvs.errors import LumimvsError
from lumimvs.executors.base import Executor, Future, set_threads


def call(fn, args, kwargs, threads, *after):
    """What a Ray worker runs: ``fn(*args, **kwargs)`` with ``threads`` torch threads (``after``: the
    results of the dependencies, only waited for)."""
    set_threads(threads)
    return fn(*args, **kwargs)


class RayFuture(Future):
    def __init__(self, ref, name: str):
        self.ref, self.name = ref, name


class RayExecutor(Executor):
    """Tasks on a Ray cluster: ``address`` of a running one (``auto``: the one on this node), or
    ``None`` to start a local one for this process (shut down by ``close``)."""

    name = "ray"

    def __init__(self, address: str | None = None, threads: int = 1, init_kwargs: dict | None = None):
        try:
            import ray
        except ImportError:
            raise LumimvsError("--executor ray: Ray is not installed (pip install 'lumimvs[ray]')") from None
        self.ray, self.threads, self._started = ray, int(threads), False
        if not ray.is_initialized():
            kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False,
                      **(init_kwargs or {})}
            if address is not None and "RAY_ADDRESS" not in os.environ and not _reachable(address):
                raise LumimvsError(f"--address {address}: no Ray cluster answers there (start one with "
                                   "`ray start --head`, or leave --address out to start a local one)")
            try:
                ray.init(address=address, **kwargs)
            except (ConnectionError, RuntimeError, ValueError) as e:
                raise LumimvsError(f"--address {address}: cannot connect to a Ray cluster ({e})") from None
            self._started = True
        self._remote = ray.remote(call)

    def submit(self, fn, *args, after: Sequence[Future] = (), gpu: bool = False, **kwargs) -> RayFuture:
        opts = {"num_cpus": self.threads, "num_gpus": 1 if gpu else 0, "max_retries": 3}
        ref = self._remote.options(**opts, name=getattr(fn, "__name__", "task")).remote(
            fn, args, kwargs, self.threads, *[f.ref for f in after])
        return RayFuture(ref, getattr(fn, "__name__", "task"))

    def gather(self, futures: Sequence[RayFuture], desc: str = "tasks", progress: bool = True) -> list[Any]:
        ray = self.ray
        pending = [f.ref for f in futures]
        results, first_error = {}, None
        with tqdm(total=len(futures), desc=desc, unit="task", disable=not progress) as bar:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    try:
                        results[ref] = ray.get(ref)
                    except Exception as e:  # noqa: BLE001 (the others still finish; the first is raised below)
                        results[ref] = None
                        first_error = first_error or e
                    bar.update(1)
        if first_error is not None:
            raise _unwrap(first_error)
        return [results[f.ref] for f in futures]

    def close(self) -> None:
        if self._started and self.ray.is_initialized():
            self.ray.shutdown()
        self._started = False


def _unwrap(e: Exception) -> Exception:
    """A task's own exception where Ray wraps it (``RayTaskError``), else ``e``."""
    cause = getattr(e, "cause", None)
    return cause if isinstance(cause, Exception) else e


def _reachable(address: str, timeout: float = 5.0) -> bool:
    """Whether something listens at ``host:port`` (``auto`` and ``ray://`` addresses: left to Ray)."""
    import socket

    if address == "auto" or "://" in address:
        return True
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False
