"""The demo's pictures: what each method matches, the depth maps, the clouds coloured by their
error, and the error bars (``lumimvs demo`` and ``benchmarks/`` draw them; matplotlib, no display).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lumimvs.io.files import atomic_path


def _pyplot():
    """matplotlib's pyplot on the file-only backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    """``fig`` as a PNG at ``path``, written atomically; the figure is closed."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    _pyplot().close(fig)
    return path


def _display(img: np.ndarray) -> np.ndarray:
    """Linear photo -> displayable sRGB-ish [0, 1]."""
    hi = float(np.percentile(img, 99.5)) or 1.0
    return np.clip(img / hi, 0, 1) ** (1 / 2.2)


def object_box(capture_dir: Path, view: int = 0, margin: int = 8) -> tuple[slice, slice]:
    """Rows and columns of the object's bounding box in ``view`` (from its mask), with a margin."""
    from lumimvs.capture.format import load_capture
    from lumimvs.features.transform import view_mask

    cap = load_capture(capture_dir)
    ys, xs = np.nonzero(view_mask(cap, view))
    H, W = cap.image.height, cap.image.width
    return (slice(max(0, ys.min() - margin), min(H, ys.max() + margin + 1)),
            slice(max(0, xs.min() - margin), min(W, xs.max() + margin + 1)))


def _figure_row(path: Path, images: list[np.ndarray], titles: list[str], suptitle: str, cmap=None) -> Path:
    plt = _pyplot()

    fig, axes = plt.subplots(1, len(images), figsize=(4.2 * len(images), 3.6), squeeze=False)
    for ax, img, title in zip(axes[0], images, titles):
        ax.imshow(img, cmap=cmap, interpolation="nearest")
        ax.set_title(title, fontsize=10)
        ax.axis("off")
    fig.suptitle(suptitle)
    fig.tight_layout()
    return _save(fig, path)


def draw_inputs(capture_dir: Path, rec_root: Path, methods, out: Path, view: int = 0) -> Path:
    """What each method matches: the full-on photo, the feature map (first 3 PCA channels), albedo."""
    from lumimvs.capture.format import load_capture
    from lumimvs.io.images import read_image

    cap = load_capture(capture_dir)
    box = object_box(capture_dir, view)
    images, titles = [], []
    if cap.has_set("fullon"):
        images.append(_display(cap.photos(view, "fullon")[0]))
        titles.append(f"full-on photo (view {view})")
    for m in methods:
        if m == "fullon":
            continue
        p = rec_root / m / "features" / f"{view:02d}.png"
        if p.exists():
            images.append(read_image(p))
            titles.append(f"{m}: matched image (3 channels)")
    return _figure_row(out, [im[box] for im in images], titles, f"inputs of the stereo matching (view {view})")


def draw_depths(capture_dir: Path, rec_root: Path, methods, out: Path, view: int = 0) -> Path:
    from lumimvs.capture.format import load_capture
    from lumimvs.features.transform import view_mask
    from lumimvs.mvs.maps import read_maps

    box = object_box(capture_dir, view)
    n_obj = max(1, int(view_mask(load_capture(capture_dir), view).sum()))
    images, titles = [], []
    maps = {m: read_maps(rec_root / m / "mvs", f"{view:02d}")[0] for m in methods}
    # one colour range for all: the 1-99 % depths of the first method (outliers saturate)
    ref = next((d[d > 0] for d in maps.values() if (d > 0).any()), np.array([0.0, 1.0]))
    lo, hi = np.percentile(ref, [1, 99])
    for m, d in maps.items():
        img = np.where(d > 0, d, np.nan)[box]
        images.append(img)
        titles.append(f"{m}: {100 * np.sum(d > 0) / n_obj:.0f} % of the object's pixels")
    plt = _pyplot()

    fig, axes = plt.subplots(1, len(images), figsize=(4.2 * len(images), 3.6), squeeze=False)
    for ax, img, title in zip(axes[0], images, titles):
        im = ax.imshow(img, cmap="turbo", vmin=lo, vmax=hi, interpolation="nearest")
        ax.set_title(title, fontsize=10)
        ax.axis("off")
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.8, label="depth, mm")
    fig.suptitle(f"filtered depth maps of view {view} (photometric + geometric PatchMatch)")
    return _save(fig, out)


def draw_clouds(capture_dir: Path, results: dict, out: Path, tau: float = 1.0, view: int = 0) -> Path:
    """Each point cloud seen from the camera of ``view``, coloured by its distance to the true surface."""
    plt = _pyplot()

    from lumimvs.capture.format import load_capture
    from lumimvs.evaluate.against_gt import ground_truth
    from lumimvs.io.ply import read_ply, read_points_ply
    from lumimvs.mvs.geometry import cams_from_object

    cap = load_capture(capture_dir)
    T = cams_from_object(cap)[view]
    K = cap.rig.camera.K
    rows, cols = object_box(capture_dir, view)
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.9), squeeze=False)
    sc = None
    for ax, (method, r) in zip(axes[0], results.items()):
        errors = Path(r["points"]).with_name("errors.ply")  # written by the evaluation: the points and their errors
        if errors.is_file():
            arr = read_ply(errors)
            xyz, err = np.stack([arr["x"], arr["y"], arr["z"]], -1).astype(np.float64), arr["error"]
        else:
            xyz, _ = read_points_ply(r["points"])
            err = ground_truth(capture_dir).distances(xyz)
        Y = xyz @ T[:3, :3].T + T[:3, 3]
        order = np.argsort(-Y[:, 2])  # far first, so that near points are drawn on top
        u = K[0, 0] * Y[order, 0] / Y[order, 2] + K[0, 2]
        v = K[1, 1] * Y[order, 1] / Y[order, 2] + K[1, 2]
        sc = ax.scatter(u, v, c=err[order], s=0.4, cmap="viridis", vmin=0, vmax=2 * tau, linewidths=0)
        ax.set_xlim(cols.start, cols.stop)
        ax.set_ylim(rows.stop, rows.start)
        ax.set_aspect("equal")
        ax.set_facecolor("black")
        ax.set_xticks([])
        ax.set_yticks([])
        i = r["taus"].index(tau)
        ax.set_title(f"{method}: {len(xyz)} points\nacc {100 * r['accuracy'][i]:.0f} %, comp {100 * r['completeness'][i]:.0f} % "
                     f"@ {tau:g} mm", fontsize=10)
    fig.colorbar(sc, ax=axes[0].tolist(), shrink=0.8, label="distance to the true surface, mm")
    fig.suptitle(f"fused point clouds from the camera of view {view}")
    return _save(fig, out)


def draw_error_bars(results: dict, out: Path) -> Path:
    plt = _pyplot()

    methods = list(results)
    taus = results[methods[0]]["taus"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, key in zip(axes, ("accuracy", "completeness")):
        w = 0.8 / len(methods)
        for k, m in enumerate(methods):
            ax.bar(np.arange(len(taus)) + k * w, [100 * a for a in results[m][key]], w, label=m)
        ax.set_xticks(np.arange(len(taus)) + 0.4 - w / 2, [f"{t:g} mm" for t in taus])
        ax.set_ylim(0, 100)
        ax.set_ylabel(f"{key}, %")
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, out)
