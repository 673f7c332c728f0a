"""The runs whose output bytes ``test_demo_hashes.py`` records: the tiny demo of the end-to-end test
and a small virtual capture, each in a child process with its threads and instruction sets pinned
and numba's kernels read from the on-disk cache.

Why: the bytes depend on
* the thread counts: OpenBLAS splits the simulator's pattern product ``lumitexels @ W`` by thread,
  torch's GEMMs in the feature network do the same; with the defaults the bytes would follow the
  machine's core count. The child gets one thread everywhere.
* whether a numba kernel was compiled in the process or loaded from its cache: the two give float32
  results that differ in the last bit (measured: 2 % of a view's radiance values, ~0.01 % of its
  16-bit pixels by 1). So a warm-up child (a smaller demo) fills the cache first, and the recorded
  run always loads cached kernels, on a clean clone as on a used checkout.
* the CPU's kernels: OpenBLAS, MKL and ATen are held to their AVX2 code paths (not verified on
  another CPU; numba still compiles for the host's instruction set). Library versions count too.

``python tests/e2e/pinned_runs.py demo OUT`` / ``capture OUT`` / ``warm`` makes one run;
``python tests/e2e/pinned_runs.py record`` prints the hashes of both, in the test's layout (re-record
only on a commit whose outputs are known to be unchanged, e.g. after a library upgrade).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: the end-to-end test's configuration (``DemoConfig`` fields)
TINY_DEMO = dict(scene="glossy-blob", scale=1 / 32, views=12, taus=(2.5, 5.0), window_radius=3, num_iterations=3,
                 simulate={"shadows": False, "supersample": 1})

#: a capture that exercises what the demo's skips: shadow rays, edge supersampling, camera noise,
#: float photos (no quantisation hides a changed last bit)
SMALL_CAPTURE = dict(scene="glossy-blob", scale=1 / 32, views=2, file_type="tiff", model="default")

PINNED_ENV = {
    "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
    "OPENBLAS_CORETYPE": "Haswell", "MKL_CBWR": "AVX2", "ATEN_CPU_CAPABILITY": "avx2",
}

#: the warm-up: every kernel of both runs with the same argument types (the cost kernels' are the
#: same for every method; the renderer's differ with and without shadows), in less time
WARM_UP_DEMO = dict(TINY_DEMO, num_iterations=1, methods=("features",))
WARM_UP_CAPTURE = dict(SMALL_CAPTURE, scale=1 / 64)


def cpu_supported() -> bool:
    """The pins need an x86-64 CPU with AVX2 and FMA (Haswell's instruction set)."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return " avx2" in flags and " fma" in flags


def run_pinned(kind: str, out: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``kind`` (``warm``, ``demo`` or ``capture``; the last two into ``out``) in a pinned child process."""
    env = {**os.environ, **PINNED_ENV}
    args = [kind] + ([str(out)] if out is not None else [])
    return subprocess.run([sys.executable, str(Path(__file__).resolve()), *args], env=env,
                          capture_output=True, text=True, check=False)


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def deterministic_metrics(doc: dict) -> dict:
    """A ``metrics.json`` without what names the run rather than its result: the absolute paths (the
    run's folder) and ``made_from`` (provenance: paths, and a digest of the ground truth's file sizes
    and modification times; the point cloud's checksum in it is hashed with the file)."""
    return {k: v for k, v in doc.items() if k != "made_from" and not (isinstance(v, str) and os.path.isabs(v))}


def demo_hashes(out: Path) -> dict[str, str]:
    """Per method: ``METHOD/points.ply`` (bytes) and ``METHOD/metrics.json`` (``deterministic_metrics``,
    keys sorted); and ``quality``, the report's last line (the JSON of ``benchmarks/quality.py``)."""
    out = Path(out)
    h = {}
    for ply in sorted(out.glob("*/points.ply")):
        m = ply.parent.name
        h[f"{m}/points.ply"] = sha256(ply.read_bytes())
        metrics = deterministic_metrics(json.loads((ply.parent / "metrics.json").read_text()))
        h[f"{m}/metrics.json"] = sha256(json.dumps(metrics, sort_keys=True).encode())
    h["quality"] = sha256((out / "report.md").read_text().strip().splitlines()[-1].encode())
    return h


def capture_hashes(out: Path) -> dict[str, str]:
    """Every photo, mask and ground-truth array of the capture, and the exposure of every photo."""
    out = Path(out)
    files = sorted(p for d in ("views", "gt") for p in (out / d).rglob("*") if p.is_file() and p.name != ".complete")
    h = {str(p.relative_to(out)): sha256(p.read_bytes()) for p in files}
    h["capture.json photos"] = sha256(json.dumps(json.loads((out / "capture.json").read_text())["photos"],
                                         sort_keys=True).encode())
    return h


def _record() -> None:
    proc = run_pinned("warm")
    if proc.returncode:
        sys.exit(proc.stderr)
    with tempfile.TemporaryDirectory() as tmp:
        for kind, hashes in (("demo", demo_hashes), ("capture", capture_hashes)):
            proc = run_pinned(kind, Path(tmp) / kind)
            if proc.returncode:
                sys.exit(proc.stderr)
            print(f"{kind.upper()} = {json.dumps(hashes(Path(tmp) / kind), indent=4)}")


def main(argv: list[str]) -> None:
    if argv == ["record"]:
        return _record()
    if argv == ["warm"]:
        from lumimvs.capture.simulate import SimulateConfig, run
        from lumimvs.demo import DemoConfig, run_demo

        with tempfile.TemporaryDirectory() as tmp:
            run_demo(Path(tmp) / "demo", DemoConfig(**WARM_UP_DEMO), progress=False)
            run(SimulateConfig(**WARM_UP_CAPTURE), Path(tmp) / "capture", progress=False)
        return None
    kind, out = argv
    if kind == "demo":
        from lumimvs.demo import DemoConfig, run_demo

        run_demo(out, DemoConfig(**TINY_DEMO), progress=False)
    elif kind == "capture":
        from lumimvs.capture.simulate import SimulateConfig, run

        run(SimulateConfig(**SMALL_CAPTURE), out, progress=False)
    else:
        sys.exit(f"unknown run {kind!r} (demo, capture, record)")


if __name__ == "__main__":
    main(sys.argv[1:])
