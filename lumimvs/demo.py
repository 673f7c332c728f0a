"""``lumimvs demo``: what exists so far, on the built-in rig.

Today: the rig (rig.json and a picture), lumitexels of a few characteristic surface points as LED
cross pictures, and the renderer's speed. It grows into the full simulate -> features -> MVS ->
evaluate demo of the shipped model.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from lumimvs.render import SurfacePoints, render_lumitexels
from lumimvs.render.sampling import sample_training_batch
from lumimvs.rig import load_rig
from lumimvs.rig.plot import plot_led_vectors, plot_rig


def characteristic_points() -> tuple[SurfacePoints, list[str]]:
    """Four points at the turntable centre facing the camera side: matte, glossy, brushed, mirror-like."""
    n = np.array([-0.6, 0.0, 0.8])
    t = np.array([0.8, 0.0, 0.6])
    names = ["matte (rho_s 0)", "glossy (alpha 0.1)", "brushed (0.02 x 0.3)", "mirror-like (alpha 0.008)"]
    k = len(names)
    return SurfacePoints(
        position=np.tile([0.0, 0.0, 45.0], (k, 1)), normal=np.tile(n, (k, 1)), tangent=np.tile(t, (k, 1)),
        rho_d=np.array([0.8, 0.3, 0.1, 0.05]), rho_s=np.array([0.0, 2.0, 5.0, 8.0]),
        alpha_x=np.array([0.2, 0.1, 0.02, 0.008]), alpha_y=np.array([0.2, 0.1, 0.3, 0.008]),
    ), names


def run_demo(out: str | Path, rig_spec: str = "lightstage-paper") -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rig = load_rig(rig_spec, scale=0.125 if rig_spec == "lightstage-paper" else None)
    rig.save(out / "rig.json")
    plot_rig(rig, out / "rig.png")
    pts, names = characteristic_points()
    lum = render_lumitexels(pts, rig, 0.0)
    if rig.leds.layout is not None:
        plot_led_vectors(rig.leds.layout, lum, names, out / "lumitexels.png")
    rng = np.random.default_rng(0)
    sample_training_batch(rig, 25, rng)  # compile the kernel before timing
    t0 = time.perf_counter()
    n = 20
    for _ in range(n):
        sample_training_batch(rig, 25, rng)
    dt = (time.perf_counter() - t0) / n
    print(f"rig {rig.name}: {rig.n_leds} LEDs, camera {rig.camera.width}x{rig.camera.height}, "
          f"{rig.turntable.num_views} views (fingerprint {rig.fingerprint()})")
    for name, v in zip(names, lum):
        print(f"  {name:<28} full-on measurement {v.sum():7.3f}, brightest LED {v.max():.3e}")
    print(f"training batch (25 point pairs, {2 * 25 * rig.n_leds / 1e6:.1f} M light evaluations): {dt * 1e3:.1f} ms")
    print(f"wrote {out / 'rig.json'}, {out / 'rig.png'}, {out / 'lumitexels.png'}")
    return out
