"""Keep freed memory in the process (glibc ``mallopt``), for the CLI and the benchmarks.

The pipeline allocates and frees the same large buffers over and over: the renderer's
``(chunk, 2, LEDs)`` lumitexels (200 MB per chunk at the defaults), PatchMatch's window tensors,
the network's activations. glibc serves every block above its mmap threshold (128 KB to 32 MB,
adaptive) with a fresh ``mmap`` and gives it back with ``munmap`` on free, so the next block starts
on pages the kernel must fault in and zero again. On virtual machines whose host takes back the
guest's free memory (Firecracker's balloon, DAMON reclaim, free page reporting) each of those
faults goes to the host (docs/results.md, "`lumimvs demo`": a capture's system time fell from 28
to 4 s).

``keep_freed_memory`` raises the mmap threshold to 1 GiB and the trim threshold to 2 GiB, so large
blocks come from the heap and freed ones are reused instead of returned. The price: the process
keeps its high-water mark of memory until it exits. A library must not change its host process's
allocator, so only ``lumimvs.cli.main`` and the benchmark scripts call this; set
``LUMIMVS_KEEP_FREED_MEMORY=0`` to leave glibc's defaults.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameter numbers (malloc.h)
MMAP_THRESHOLD = 1 << 30
TRIM_THRESHOLD = 2**31 - 1  # mallopt takes an int


def keep_freed_memory() -> bool:
    """Tune glibc's malloc as described above; True if it was applied (Linux with glibc, not disabled)."""
    if os.environ.get("LUMIMVS_KEEP_FREED_MEMORY", "1") == "0" or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and other libcs have no mallopt
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
