"""The signed error of reconstructions as a field: its smooth part and the rest, per band of normal
elevation, and how far two reconstructions share it (``lumimvs.evaluate.error_field``). Numbers:
docs/results.md, "The error of the features is a smooth bias".

    python benchmarks/error_field.py --gt CAPTURE REC_OR_PLY [...] [--radius 3] [--tau 1]

Prints three tables (per reconstruction; the median signed error per elevation band; the
correlation of the smooth parts at the same places of the true surface), writes
``benchmarks/results/error_field.json`` and a map of each smooth part over the normal's azimuth and
elevation, ``benchmarks/results/error_field.png``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import RESULTS, finish, point_cloud_paths, print_table  # noqa: E402

from lumimvs.errors import LumimvsError  # noqa: E402
from lumimvs.evaluate.against_gt import ground_truth  # noqa: E402
from lumimvs.evaluate.error_field import by_elevation, field_at, signed_errors, smooth_part  # noqa: E402
from lumimvs.io.files import atomic_path  # noqa: E402
from lumimvs.io.ply import read_points_ply  # noqa: E402


def plot(path: Path, names: list[str], normals: list[np.ndarray], smooth: list[np.ndarray]) -> None:
    """One panel per reconstruction: the median smooth error per cell of normal azimuth x elevation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(names), figsize=(3.6 * len(names) + 1.2, 3.4), squeeze=False,
                             layout="constrained")
    az_edges, el_edges = np.linspace(-180, 180, 37), np.linspace(-90, 90, 19)
    for ax, name, n, s in zip(axes[0], names, normals, smooth):
        az, el = np.degrees(np.arctan2(n[:, 1], n[:, 0])), np.degrees(np.arcsin(np.clip(n[:, 2], -1, 1)))
        ia = np.clip(np.digitize(az, az_edges) - 1, 0, len(az_edges) - 2)
        ie = np.clip(np.digitize(el, el_edges) - 1, 0, len(el_edges) - 2)
        grid = np.full((len(el_edges) - 1, len(az_edges) - 1), np.nan)
        for (e, a) in set(zip(ie.tolist(), ia.tolist())):
            m = (ie == e) & (ia == a)
            if m.sum() >= 10:
                grid[e, a] = np.median(s[m])
        im = ax.imshow(grid, origin="lower", extent=(-180, 180, -90, 90), aspect="auto", cmap="RdBu_r", vmin=-1.5, vmax=1.5)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("normal azimuth (deg)")
    axes[0][0].set_ylabel("normal elevation (deg)")
    fig.colorbar(im, ax=axes[0].tolist(), label="smooth signed error (mm, + outside)")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def short_names(paths: list[Path]) -> list[str]:
    """The fewest trailing parts of each path that tell them all apart (``a/features``, ``b/features``)."""
    parts = [p.resolve().parts for p in paths]
    for k in range(1, max(map(len, parts)) + 1):
        names = ["/".join(p[-k:]) for p in parts]
        if len(set(names)) == len(names):
            return names
    return [str(p) for p in paths]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recs", nargs="+", type=Path, help="Reconstruction folders (their points.ply) or point clouds.")
    ap.add_argument("--gt", type=Path, required=True, help="The simulated capture they reconstruct (its gt/mesh.ply).")
    ap.add_argument("--radius", type=float, default=3.0, help="Radius (mm) of the smooth part's median.")
    ap.add_argument("--tau", type=float, default=1.0, help="Distance (mm) of the accuracy columns.")
    ap.add_argument("--step", type=float, default=20.0, help="Width (deg) of the elevation bands.")
    args = ap.parse_args()
    plys = point_cloud_paths(args.recs, "error_field")
    try:
        g = ground_truth(args.gt)  # the dense samples lumimvs evaluate measures against, with their normals
    except LumimvsError as e:
        sys.exit(f"error_field: {e}")
    at = g.surface[:: max(1, len(g.surface) // 8000)]  # where the smooth parts are compared
    names = short_names(args.recs)
    rows, bands, record, normals, smooths, fields = [], [], [], [], [], []
    for rec, ply, name in zip(args.recs, plys, names):
        try:
            points = read_points_ply(ply)[0]
        except LumimvsError as e:
            sys.exit(f"error_field: {e}")
        keep, s, n = signed_errors(points, g.surface, g.surface_normals, tree=g.surface_tree)
        low = smooth_part(points[keep], s, args.radius)
        q25, q50, q75 = np.percentile(s, [25, 50, 75])
        r = {"reconstruction": name, "points": int(keep.sum()), "left out (> 6 mm)": int((~keep).sum()),
             f"acc @ {args.tau:g} mm": round(100 * float((np.abs(s) <= args.tau).mean()), 1),
             "median": round(float(q50), 2), "IQR": round(float(q75 - q25), 2),
             "smooth std": round(float(low.std()), 2), "rest std": round(float((s - low).std()), 2),
             "acc, smooth part removed": round(100 * float((np.abs(s - low) <= args.tau).mean()), 1),
             "acc, rest removed": round(100 * float((np.abs(low) <= args.tau).mean()), 1)}
        rows.append(r)
        el = by_elevation(s, n, args.tau, args.step)
        bands.append({"reconstruction": name, **{f"{b['elevation_from']:.0f}..{b['elevation_to']:.0f}": round(b["median"], 2)
                                                 for b in el}})
        fields.append(field_at(points[keep], s, at, args.radius))
        record.append({**r, "path": str(rec), "by_elevation": el})
        normals.append(n)
        smooths.append(low)
    print_table(rows, list(rows[0]))
    print()
    print_table(bands, list(dict.fromkeys(k for b in bands for k in b)))
    F = np.array(fields)
    ok = np.isfinite(F).all(0)
    corr = np.corrcoef(F[:, ok]) if len(F) > 1 and ok.sum() > 2 else np.ones((1, 1))
    if len(F) > 1:
        print(f"\ncorrelation of the smooth parts ({args.radius:g} mm) at {int(ok.sum())} places of the true surface:")
        print_table([{"": names[i], **{names[j]: round(float(corr[i, j]), 3) for j in range(len(F))}} for i in range(len(F))],
                    ["", *names])
    plot(RESULTS / "error_field.png", names, normals, smooths)
    finish("error_field", {"gt": str(args.gt), "radius": args.radius, "tau": args.tau, "runs": record,
                           "correlation": corr.round(4).tolist(), "places": int(ok.sum())})


if __name__ == "__main__":
    main()
