"""Copy a capture with per-pixel photo noise, to tell a renderer's noise from its physics.

Every photo of the copy is its original times ``N(1, sigma)`` per pixel and channel (before the
pos - neg rebuild, as a path tracer's Monte-Carlo noise or a camera's shot noise is), re-quantised
to the capture's integers. The high-frequency part of the rebuilt measurements (their difference
from a 7 x 7 box filter, relative to the filtered vector; median over interior object pixels)
is printed for the original, the copy and any ``--compare`` captures, so ``sigma`` can be chosen to
give the copy the noise of another renderer's capture of the same scene. Numbers: docs/results.md,
"Independent renderer (Mitsuba 3)".

    python benchmarks/photo_noise.py CAPTURE --sigma 0.04 --out NOISY [--compare OTHER_CAPTURE]
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np
from scipy import ndimage

from lumimvs.capture.format import load_capture
from lumimvs.io.images import read_image, write_image


def high_frequency_noise(capture, view: int = 0, size: int = 7) -> float:
    """Median ``|B - box(B)| / |box(B)|`` of the rebuilt measurement vectors over pixels at least
    ``size`` px inside the mask."""
    b = capture.measurements(view).reshape(capture.image.height, capture.image.width, -1)
    mask = capture.mask(view)
    inner = ndimage.binary_erosion(mask > 0, iterations=size) if mask is not None else np.ones(b.shape[:2], bool)
    smooth = ndimage.uniform_filter(b, size=(size, size, 1), mode="nearest")
    num = np.linalg.norm((b - smooth)[inner], axis=-1)
    den = np.linalg.norm(smooth[inner], axis=-1)
    return float(np.median(num / np.maximum(den, 1e-12)))


def noisy_copy(src: Path, out: Path, sigma: float, seed: int) -> Path:
    cap = load_capture(src)
    if out.exists():
        raise SystemExit(f"{out} exists")
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp, ignore=shutil.ignore_patterns("*.png", "*.tif", "*.tiff"))
    rng = np.random.default_rng(seed)
    vmax = cap.image.max_value
    for v in range(cap.num_views):
        mask = cap.mask_path(v)
        for p in sorted(cap.view_dir(v).iterdir()):
            dst = tmp / p.relative_to(src)
            if p.suffix not in (".png", ".tif", ".tiff"):
                continue
            if mask is not None and p.name == mask.name:
                shutil.copy2(p, dst)
                continue
            raw = read_image(p)
            x = raw.astype(np.float64) * rng.normal(1.0, sigma, raw.shape)
            if raw.dtype.kind in "ui":
                x = np.clip(np.rint(x), 0, vmax)
            write_image(dst, x.astype(raw.dtype))
    if (src / "gt").exists():  # the ground truth whole, images included: only the photos get noise
        shutil.copytree(src / "gt", tmp / "gt", dirs_exist_ok=True)
    tmp.rename(out)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("capture", type=Path)
    ap.add_argument("--sigma", type=float, required=True, help="relative noise per photo pixel")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--compare", type=Path, action="append", default=[], help="captures to measure as well")
    args = ap.parse_args()
    noisy_copy(args.capture, args.out, args.sigma, args.seed)
    rows = {str(c): high_frequency_noise(load_capture(c)) for c in (args.capture, args.out, *args.compare)}
    print("| capture | high-frequency part of the measurements (median, view 0) |\n|---|---|")
    for name, hf in rows.items():
        print(f"| {name} | {100 * hf:.2f} % |")
    print(json.dumps({"sigma": args.sigma, "high_frequency": rows}))


if __name__ == "__main__":
    main()
