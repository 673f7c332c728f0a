"""Pictures of a rig for people: the box, the camera and the working volume; LED cross pictures."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lumimvs.io.files import atomic_path
from lumimvs.rig.layout import FACES, BoxLayout
from lumimvs.rig.rig import Rig


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_rig(rig: Rig, path: str | Path) -> Path:
    """A 3D view of LEDs (coloured by face), camera frustum and working volume, plus the cross layout."""
    plt = _plt()
    fig = plt.figure(figsize=(12, 6))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    p = rig.leds.positions
    step = max(1, len(p) // 3000)
    layout = rig.leds.layout
    colour = layout.face_index()[::step] if isinstance(layout, BoxLayout) else "tab:orange"
    ax.scatter(p[::step, 0], p[::step, 1], p[::step, 2], s=1, c=colour, cmap="tab10", vmin=0, vmax=9)
    cam = rig.camera
    corners = np.array([[0, 0], [cam.width - 1, 0], [cam.width - 1, cam.height - 1], [0, cam.height - 1]], float)
    o, d = cam.pixel_rays(corners)
    depth = np.linalg.norm(o - rig.working_volume.mean(axis=0))
    for k in range(4):
        a, b = o + depth * d[k], o + depth * d[(k + 1) % 4]
        ax.plot(*np.stack([o, a]).T, color="k", lw=0.8)
        ax.plot(*np.stack([a, b]).T, color="k", lw=0.8)
    lo, hi = rig.working_volume
    r = max(abs(lo[:2]).max(), abs(hi[:2]).max())
    phi = np.linspace(0, 2 * np.pi, 100)
    for z in (lo[2], hi[2]):
        ax.plot(r * np.cos(phi), r * np.sin(phi), np.full_like(phi, z), color="tab:red", lw=1)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title(f"{rig.name}: {rig.n_leds} LEDs, camera {cam.width}x{cam.height}, {rig.turntable.num_views} views")
    ax.set_box_aspect((1, 1, 1))
    ax2 = fig.add_subplot(1, 2, 2)
    if isinstance(layout, BoxLayout):
        _draw_cross(ax2, layout, rig.leds.intensities / rig.leds.intensities.max(), "relative LED intensity")
    else:
        ax2.text(0.5, 0.5, "no box layout", ha="center")
        ax2.set_axis_off()
    with atomic_path(path) as tmp:
        fig.tight_layout()
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)


def _draw_cross(ax, layout: BoxLayout, values: np.ndarray, label: str, cmap="viridis"):
    img = layout.to_image(np.asarray(values, dtype=np.float64), fill=np.nan)
    im = ax.imshow(img, cmap=cmap, interpolation="nearest")
    n = layout.leds_per_side
    r, c = layout.pixel_of_led()
    for f, name in enumerate(FACES):
        sel = layout.face_index() == f
        ax.text(c[sel].mean(), r[sel].mean(), name, color="w", ha="center", va="center", fontsize=9,
                bbox=dict(facecolor="k", alpha=0.3, lw=0))
    ax.set_xticks([])
    ax.set_yticks([])
    ax.figure.colorbar(im, ax=ax, fraction=0.04, label=label)
    ax.set_title(f"LED cross layout ({n} x {n} per face)")


def plot_led_vectors(layout: BoxLayout, vectors: np.ndarray, titles: list[str], path: str | Path,
                     log: bool = True) -> Path:
    """Per-LED vectors (lumitexels or patterns) ``(N, L)`` as cross pictures side by side."""
    plt = _plt()
    vectors = np.atleast_2d(vectors)
    fig, axes = plt.subplots(1, len(vectors), figsize=(3.2 * len(vectors), 4.2), squeeze=False)
    for ax, v, title in zip(axes[0], vectors, titles):
        shown = np.log10(np.maximum(v, v.max() * 1e-4)) if log and v.max() > 0 else v
        _draw_cross(ax, layout, shown, "log10 value" if log else "value", cmap="magma")
        ax.set_title(title, fontsize=9)
    with atomic_path(path) as tmp:
        fig.tight_layout()
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return Path(path)
