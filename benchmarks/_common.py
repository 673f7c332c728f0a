"""Shared helpers of the benchmark scripts: a printed table and a JSON record."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

from lumimvs.allocator import keep_freed_memory
from lumimvs.io.files import write_json_atomic

RESULTS = Path(__file__).parent / "results"
# the benchmarks time what the CLI runs, and the CLI keeps freed memory (lumimvs/allocator.py)
KEEPS_FREED_MEMORY = keep_freed_memory()


def machine() -> dict:
    import torch

    return {"cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "python": platform.python_version(),
            "torch": torch.__version__, "machine": platform.machine(), "keeps_freed_memory": KEEPS_FREED_MEMORY}


def point_cloud_paths(recs: list[Path], who: str) -> list[Path]:
    """``REC/points.ply`` of each reconstruction folder (a file is taken as the cloud itself); exits
    naming the missing ones."""
    plys = [rec / "points.ply" if rec.is_dir() else rec for rec in recs]
    missing = [str(p) for p in plys if not p.is_file()]
    if missing:
        raise SystemExit(f"{who}: no such point cloud: {', '.join(missing)}")
    return plys


def print_table(rows: list[dict], columns: list[str]) -> None:
    widths = [max(len(c), *(len(str(r.get(c, ""))) for r in rows)) for c in columns]
    print("| " + " | ".join(c.ljust(w) for c, w in zip(columns, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in rows:
        print("| " + " | ".join(str(r.get(c, "")).ljust(w) for c, w in zip(columns, widths)) + " |")


def write_record(name: str, record: dict, also: Path | None = None) -> dict:
    """Write ``benchmarks/results/NAME.json`` (and ``also/NAME.json``: a copy next to a run's cache,
    which a concurrent run with another cache does not replace), with the machine and the date."""
    record = {**record, "machine": machine(), "date": time.strftime("%Y-%m-%d")}
    for folder in (RESULTS, also):
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
            write_json_atomic(folder / f"{name}.json", record)
    return record


def finish(name: str, record: dict) -> None:
    """``write_record``, and print the record as the last line."""
    print(json.dumps(write_record(name, record)))


def best_time(fn, repeats: int, min_seconds: float = 0.0) -> float:
    """Best wall time of ``fn()`` over ``repeats`` runs (and at least ``min_seconds`` in total)."""
    best, total, n = float("inf"), 0.0, 0
    while n < repeats or total < min_seconds:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best, total, n = min(best, dt), total + dt, n + 1
    return best
