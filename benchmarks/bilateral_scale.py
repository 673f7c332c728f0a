"""Does the comparison of the learned features with the photos depend on the bilateral weights'
absolute colour scale?

``PatchMatchConfig.sigma_color`` (0.2) is absolute, while PCA features have an RMS of a few units
and photos lie in [0, 1]: the bilateral window weights are much more selective for features than
for photos. This reconstructs a capture with each method twice, once with the default and once
with ``sigma_color`` scaled by the images' RMS (``0.2 * rms``: the same selectivity relative to each
image's contrast), reusing the feature maps, and prints accuracy / completeness at each tau.

    python benchmarks/bilateral_scale.py CAPTURE --rec-root DIR [--methods features,fullon] [--views N]

``--rec-root`` holds ``<method>/features`` (e.g. a demo's ``rec/``): they are copied, not recomputed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, print_table  # noqa: E402

from lumimvs.evaluate.against_gt import evaluate_reconstruction  # noqa: E402
from lumimvs.features.transform import FeatureConfig  # noqa: E402
from lumimvs.io.files import load_npy  # noqa: E402
from lumimvs.io.images import read_image  # noqa: E402
from lumimvs.mvs.context import image_rms  # noqa: E402
from lumimvs.mvs.patchmatch import PatchMatchConfig  # noqa: E402
from lumimvs.pipeline import ReconstructConfig  # noqa: E402
from lumimvs.pipeline import run as reconstruct  # noqa: E402


def features_rms(rec: Path) -> float:
    """Mean over views of the images' RMS inside their masks (what PatchMatch matches)."""
    vals = []
    for f in sorted((rec / "features").glob("[0-9][0-9].npy")):
        img = torch.from_numpy(np.asarray(load_npy(f, ndim=3))).permute(2, 0, 1)
        mask = torch.from_numpy(read_image(rec / "masks" / f"{f.stem}.png") > 127)
        vals.append(image_rms(img, mask))
    return float(np.mean(vals))


def add(rows: list, record: dict, method: str, label: str, sigma: float, rms: float, m: dict, seconds: str) -> None:
    """One table row and JSON entry from an evaluation's metrics."""
    row = {"method": method, "image RMS": f"{rms:.3f}", "sigma_color": f"{sigma:.4g} ({label})",
           "points": m["n_points"], "s": seconds}
    for t, a, c in zip(m["tau"], m["accuracy"], m["completeness"]):
        row[f"acc/comp @{t:g}"] = f"{100 * a:.1f} / {100 * c:.1f}"
    rows.append(row)
    record[f"{method}/{label}"] = {"sigma_color": sigma, "rms": rms, "accuracy": m["accuracy"],
                                   "completeness": m["completeness"], "taus": m["tau"], "n_points": m["n_points"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("capture", type=Path)
    ap.add_argument("--rec-root", type=Path, required=True, help="folder with <method>/features to reuse")
    ap.add_argument("--methods", default="features,fullon")
    ap.add_argument("--out", type=Path, default=Path("runs/bilateral_scale"))
    ap.add_argument("--taus", default="0.5,1,2")
    ap.add_argument("--reuse-default", action="store_true",
                    help="take the default sigma_color's figures from --rec-root/<method>/metrics.json (a demo's)")
    args = ap.parse_args(argv)
    taus = [float(t) for t in args.taus.split(",")]

    rows, record = [], {}
    for method in args.methods.split(","):
        src = args.rec_root / method
        rms = features_rms(src)
        for label, sigma in (("absolute 0.2", 0.2), ("0.2 x RMS", 0.2 * rms)):
            rec = args.out / f"{method}-{sigma:.4g}"
            if args.reuse_default and sigma == 0.2:
                m = json.loads((src / "metrics.json").read_text())
                add(rows, record, method, label, sigma, rms, m, "(demo)")
                continue
            if not (rec / "features").exists():
                rec.mkdir(parents=True, exist_ok=True)
                shutil.copytree(src / "features", rec / "features")
                shutil.copytree(src / "masks", rec / "masks")
            model = "default" if method == "features" else None
            cfg = ReconstructConfig(features=FeatureConfig(method=method, model=model),
                                    patchmatch=dataclasses.replace(PatchMatchConfig(), sigma_color=float(sigma)))
            t0 = time.perf_counter()
            ply = reconstruct(cfg, args.capture, rec, progress=False)
            seconds = time.perf_counter() - t0
            m = evaluate_reconstruction(ply, args.capture, taus, out_dir=rec, overwrite=True)
            add(rows, record, method, label, sigma, rms, m, f"{seconds:.0f}")
            print_table(rows[-1:], list(rows[-1]))
    print()
    print_table(rows, list(rows[0]))
    finish("bilateral_scale", {"capture": str(args.capture), "results": record})


if __name__ == "__main__":
    main()
