"""Our renderer against Mitsuba 3 on one view: the same pixels' rebuilt measurement vectors.

    python benchmarks/renderer_crosscheck.py [--scene glossy-blob] [--view 0] [--spp 16,64,256]

Both render the shipped model's pos/neg pattern photos (radiance, before exposure and camera
noise) of one view at 512 x 375; the measurements are rebuilt as in a capture
(``B = radiometric_scale (scale_pos B_pos - scale_neg B_neg)``, RGB x patterns per pixel). Per pixel
of the object's interior (whose 7 x 7 neighbourhood is all object) it reports the relative
difference ``|B_mitsuba - B_ours| / |B_ours|`` and the angle between the vectors, split into

* bias: the low-frequency part, the difference of the two 7 x 7 box-filtered measurement fields;
* noise: the rest, the high-frequency residual (Mitsuba's Monte-Carlo noise; ours has none);

and, from a second Mitsuba render with another seed, the Monte-Carlo noise itself
(``|B_1 - B_2| / sqrt(2) / |B_ours|``) against the samples per pixel. Medians over the pixels.
Prints a table and writes ``benchmarks/results/renderer_crosscheck.json`` (another scene:
``renderer_crosscheck-SCENE.json``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import binary_erosion, uniform_filter

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, print_table  # noqa: E402

from lumimvs.capture.scenes import load_scene  # noqa: E402
from lumimvs.capture.simulate import SimulateConfig, build_pattern_sets, render_view  # noqa: E402
from lumimvs.rig import Rig, Turntable, load_rig  # noqa: E402


def measurements(photos: np.ndarray, sets, names: list[str], rig: Rig) -> np.ndarray:
    """Radiance photos ``(H, W, 3, n_photos)`` -> the model set's measurements ``(H, W, 3 m)``."""
    s = next(p for p in sets if p.name == "model")
    col = {n: i for i, n in enumerate(names)}
    out = []
    for i, pos in enumerate(s.pos):
        b = s.scale_pos[i] * photos[..., col[pos]]
        if s.neg[i] is not None:
            b = b - s.scale_neg[i] * photos[..., col[s.neg[i]]]
        out.append(rig.radiometric_scale * b)
    return np.stack(out, axis=-1).reshape(photos.shape[:2] + (-1,))


def box7(field: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """7 x 7 box mean of a vector field over the mask's pixels only."""
    w = uniform_filter(mask.astype(np.float64), 7, mode="constant")
    out = np.stack([uniform_filter(field[..., k] * mask, 7, mode="constant") for k in range(field.shape[-1])], -1)
    return out / np.maximum(w, 1e-12)[..., None]


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-30)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def compare(b_mit: np.ndarray, b_ours: np.ndarray, b_mit2: np.ndarray, mask: np.ndarray) -> dict:
    inner = binary_erosion(mask, np.ones((7, 7), bool))
    bias = box7(b_mit, mask) - box7(b_ours, mask)
    o, m = b_ours[inner], b_mit[inner]
    bv = bias[inner]
    norm = np.linalg.norm(o, axis=-1)
    noise_vec = (m - o) - bv
    med = lambda x: float(np.median(x))  # noqa: E731
    return {
        "pixels": int(inner.sum()),
        "rel_total": med(np.linalg.norm(m - o, axis=-1) / norm),
        "rel_bias": med(np.linalg.norm(bv, axis=-1) / norm),
        "rel_noise": med(np.linalg.norm(noise_vec, axis=-1) / norm),
        "deg_total": med(angle_deg(m, o)),
        "deg_bias": med(angle_deg(o + bv, o)),
        "deg_noise": med(angle_deg(m, o + bv)),
        "rel_mc_noise": med(np.linalg.norm(m - b_mit2[inner], axis=-1) / np.sqrt(2) / norm),
        "deg_mc_noise": med(angle_deg(m, b_mit2[inner]) / np.sqrt(2)),
        "mean_ratio": float(np.mean(np.linalg.norm(m, axis=-1)) / np.mean(norm)),
    }


def compare_samplers(scene_name: str, samplers: list[str], spp: int) -> None:
    """Per-photo Monte-Carlo noise (two seeds) of each sampler, on the first two pattern photos."""
    from lumimvs.capture import mitsuba_render as mr
    from lumimvs.rig import Camera

    base = load_rig("lightstage-paper", 1.0)
    c, s = base.camera, 128 / base.camera.width
    K = c.K.copy()
    K[:2, :2] *= s
    K[:2, 2] = (K[:2, 2] + 0.5) * s - 0.5
    rig = Rig(base.leds, Camera(128, int(round(c.height * s)), K, c.cam_from_world), base.turntable,
              base.working_volume, base.radiometric_scale, base.name)  # square pixels
    scene = load_scene(scene_name, rig.working_volume)
    _, names, W = build_pattern_sets(SimulateConfig(patterns=("model",)), rig)
    stage = mr.MitsubaLightstage(scene, rig)
    rows, record = [], {"scene": scene_name, "spp": spp, "width": 128, "by_sampler": {}}
    for sampler in samplers:
        mr.SAMPLER = sampler
        stage._sensors.clear()
        t0, noise = time.perf_counter(), []
        for k in (0, 1):
            a, b = (stage.render(W[:, k], 0.0, spp, seed) for seed in (1, 2))
            lit = (a + b).sum(-1) > 0.05 * (a + b).sum(-1).max()
            noise.append(float(np.median(np.abs(a - b)[lit] / (a + b)[lit] * np.sqrt(2))))
        record["by_sampler"][sampler] = {"rel_noise": noise, "seconds": time.perf_counter() - t0}
        rows.append({"sampler": sampler, f"relative noise per pixel, {names[0]} / {names[1]} (%)":
                     f"{100 * noise[0]:.1f} / {100 * noise[1]:.1f}"})
    print_table(rows, list(rows[0]))
    finish("renderer_crosscheck_samplers", record)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="glossy-blob")
    ap.add_argument("--view", type=int, default=0, help="turntable view of the 24")
    ap.add_argument("--spp", default="16,64,256", help="comma-separated Mitsuba samples per pixel")
    ap.add_argument("--max-depth", type=int, default=8)
    ap.add_argument("--samplers", default=None,
                    help="instead: the Monte-Carlo noise of Mitsuba's samplers (comma-separated, e.g. "
                         "independent,multijitter) at the first --spp, 128 x 94 pixels")
    ap.add_argument("--exact-shadows", action="store_true", help="ours: one shadow ray per LED (default: per 80 mm cell)")
    args = ap.parse_args(argv)

    if args.samplers:
        return compare_samplers(args.scene, args.samplers.split(","), int(args.spp.split(",")[0]))
    rig = load_rig("lightstage-paper", 0.125)
    rig = Rig(rig.leds, rig.camera, Turntable.uniform(24), rig.working_volume, rig.radiometric_scale, rig.name)
    scene = load_scene(args.scene, rig.working_volume)
    theta = float(rig.turntable.angles[args.view])
    base = SimulateConfig(scene=args.scene, patterns=("model",), supersample=2, supersample_all=True,
                          shadow_cell_mm=0.0 if args.exact_shadows else 80.0, max_depth=args.max_depth)
    sets, names, W = build_pattern_sets(base, rig)
    t0 = time.perf_counter()
    ours = render_view(scene, rig, theta, W, base)
    t_ours = time.perf_counter() - t0
    b_ours = measurements(ours.photos, sets, names, rig)
    rows, record = [], {"scene": args.scene, "view": args.view, "photos": len(names), "ours_seconds": t_ours,
                        "ours": {"supersample_all": 2, "shadow_cell_mm": base.shadow_cell_mm}, "by_spp": {}}
    for spp in (int(s) for s in args.spp.split(",")):
        runs = []
        for seed in (0, 1):
            t0 = time.perf_counter()
            r = render_view(scene, rig, theta, W, SimulateConfig(**{**base.to_dict(), "patterns": ("model",),
                                                                    "renderer": "mitsuba", "spp": spp, "seed": seed}))
            runs.append((r, time.perf_counter() - t0))
        res = compare(measurements(runs[0][0].photos, sets, names, rig), b_ours,
                      measurements(runs[1][0].photos, sets, names, rig), ours.mask)
        res["seconds"] = runs[0][1]
        record["by_spp"][spp] = res
        rows.append({"spp": spp, "pixels": res["pixels"], "|B| ratio": f"{res['mean_ratio']:.4f}",
                     "rel diff total / bias / noise (%)":
                         f"{100 * res['rel_total']:.2f} / {100 * res['rel_bias']:.2f} / {100 * res['rel_noise']:.2f}",
                     "angle total / bias / noise (deg)":
                         f"{res['deg_total']:.2f} / {res['deg_bias']:.2f} / {res['deg_noise']:.2f}",
                     "MC noise, 2 seeds (% / deg)": f"{100 * res['rel_mc_noise']:.2f} / {res['deg_mc_noise']:.2f}",
                     "Mitsuba s": f"{res['seconds']:.0f}"})
        print_table(rows, list(rows[0]))
        print(flush=True)
    finish("renderer_crosscheck" if args.scene == "glossy-blob" else f"renderer_crosscheck-{Path(args.scene).stem}", record)


if __name__ == "__main__":
    main()
