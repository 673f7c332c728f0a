"""Completeness by region of the ground truth, per reconstruction: which side (facing the turntable's
axis or away from it) and which height band a reconstruction misses (``lumimvs.evaluate.regions``).
Numbers: docs/results.md, "Shipping model 4".

    python benchmarks/completeness_regions.py --gt CAPTURE REC_OR_PLY [...] [--tau 1] [--bands 4]

Prints one row per reconstruction (completeness % per region, the regions' sample counts in the
header) and writes ``benchmarks/results/completeness_regions.json``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, point_cloud_paths, print_table  # noqa: E402

from lumimvs.evaluate.against_gt import ground_truth  # noqa: E402
from lumimvs.evaluate.regions import completeness_by_region  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recs", nargs="+", type=Path, help="Reconstruction folders (their points.ply) or point clouds.")
    ap.add_argument("--gt", type=Path, required=True, help="The simulated capture they reconstruct (its gt/).")
    ap.add_argument("--tau", type=float, default=1.0, help="Completeness distance (mm).")
    ap.add_argument("--bands", type=int, default=4, help="Height bands (equal numbers of samples).")
    args = ap.parse_args()
    plys = point_cloud_paths(args.recs, "completeness_regions")
    samples = ground_truth(args.gt).visible
    mesh = trimesh.load(args.gt / "gt" / "mesh.ply", force="mesh")
    # the samples lie on the mesh, ~0.1 mm apart; the nearest vertex's normal is the surface's
    normals = np.asarray(mesh.vertex_normals)[cKDTree(mesh.vertices).query(samples)[1]]
    rows, record = [], []
    for rec, ply in zip(args.recs, plys):
        points = np.asarray(trimesh.load(ply).vertices)
        regions = completeness_by_region(points, samples, normals, args.tau, args.bands)
        name = lambda g: f"{g['side']} z {g['z_from']:.0f}-{g['z_to']:.0f} ({g['samples']})"  # noqa: E731
        rows.append({"reconstruction": str(rec), "all": round(100 * float(np.average(
            [g["completeness"] for g in regions], weights=[g["samples"] for g in regions])), 1),
            **{name(g): round(100 * g["completeness"], 1) for g in regions}})
        record.append({"reconstruction": str(rec), "regions": regions})
    print_table(rows, list(rows[0]))
    finish("completeness_regions", {"gt": str(args.gt), "tau": args.tau, "bands": args.bands, "runs": record})


if __name__ == "__main__":
    main()
