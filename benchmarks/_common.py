"""Shared helpers of the benchmark scripts: a printed table and a JSON record."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

from lumimvs.allocator import keep_freed_memory

RESULTS = Path(__file__).parent / "results"
# the benchmarks time what the CLI runs, and the CLI keeps freed memory (lumimvs/allocator.py)
KEEPS_FREED_MEMORY = keep_freed_memory()


def machine() -> dict:
    import torch

    return {"cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "python": platform.python_version(),
            "torch": torch.__version__, "machine": platform.machine(), "keeps_freed_memory": KEEPS_FREED_MEMORY}


def print_table(rows: list[dict], columns: list[str]) -> None:
    widths = [max(len(c), *(len(str(r.get(c, ""))) for r in rows)) for c in columns]
    print("| " + " | ".join(c.ljust(w) for c, w in zip(columns, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in rows:
        print("| " + " | ".join(str(r.get(c, "")).ljust(w) for c, w in zip(columns, widths)) + " |")


def finish(name: str, record: dict) -> None:
    """Write ``benchmarks/results/NAME.json`` and print the record as the last line."""
    record = {**record, "machine": machine(), "date": time.strftime("%Y-%m-%d")}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record))


def best_time(fn, repeats: int, min_seconds: float = 0.0) -> float:
    """Best wall time of ``fn()`` over ``repeats`` runs (and at least ``min_seconds`` in total)."""
    best, total, n = float("inf"), 0.0, 0
    while n < repeats or total < min_seconds:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best, total, n = min(best, dt), total + dt, n + 1
    return best
