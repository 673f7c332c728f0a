"""The paper's ``fig:feature_space``: learned features of a synthetic ball with one homogeneous BRDF.

A sphere with one GGX material (default: rho_d 0.5, rho_s 3, alpha 0.15) sits in the middle of
the ``lightstage-paper`` working volume and is seen by the rig's camera at turntable angle 0, in
a ``--size`` x ``--size`` crop around the ball (the full-resolution camera resampled so that the
ball fills the crop). Per pixel the ray is intersected with the sphere, the lumitexel rendered
(``render_lumitexels``), each model's own patterns measure it (``FeatureNet.measure``, eval mode:
no noise), and the network turns the measurements into a feature. Per model the features are
projected to 3-D by PCA and each channel stretched to [0, 1] (as the paper's caption says), giving
one RGB panel:

* the intensity-sensitive branch alone (Table 1's ``S3`` run),
* the intensity-insensitive branch alone (``I5``),
* the shipped two-branch model (``--model default``).

The paper: the sensitive branch's features hardly vary along the azimuth (at equal shading they
are alike), the insensitive branch's do, the combination has both. Two numbers per feature set
say the same without eyes:

* ``intensity R^2``: the share of the feature variance explained by the pixel's brightness alone
  (its full-on value, pixels binned into 64 brightness quantiles): near 1 if the feature is
  (almost) a function of the intensity;
* ``polar R^2``: the same for the angle between the normal and the direction to the camera: near 1
  if the features form rings around the view axis (no variation along the azimuth, the paper's
  observation for the sensitive branch);
* ``twins``: the share of pixels that have a feature "twin" elsewhere on the ball: a pixel whose
  normal is more than 15 deg away but whose feature is nearer than the pixels 4-6 deg away are on
  average. Such pixels a matcher could confuse with a far part of the object; 0 is best.

The table also lists the two branches of the shipped model (its codes before the combine layer).
The PNG goes to ``docs/feature_space.png``; the last line is JSON (``benchmarks/_common.finish``).

    python benchmarks/feature_space.py [--size 128] [--sensitive RUN] [--insensitive RUN] [--model default]
        [--out docs/feature_space.png] [--threads 1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, print_table  # noqa: E402

from lumimvs.features.pca import fit_pca  # noqa: E402
from lumimvs.model.network import load_model, resolve_model_dir  # noqa: E402
from lumimvs.render.lumitexel import render_lumitexels  # noqa: E402
from lumimvs.render.points import SurfacePoints  # noqa: E402
from lumimvs.rig import get_preset  # noqa: E402

TABLE1 = Path("runs/table1/lightstage-paper-3000")


def set_threads(n: int) -> None:
    """``n`` threads for torch and for the numba renderer."""
    import numba

    torch.set_num_threads(n)
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))


def ball_pixels(rig, centre: np.ndarray, radius: float, size: int, margin: float = 1.06):
    """The rig camera's pixels around the ball's image, ``size`` x ``size``, intersected with the ball.

    Returns ``hit (size, size)`` bool, world points ``(P, 3)`` and unit normals ``(P, 3)`` of the hit
    pixels (row-major order), and the crop's pixel pitch in full-resolution pixels.
    """
    cam = rig.camera
    (u0, v0), z = cam.project(centre)
    # the ball's image radius (pinhole, distortion ignored for the crop's size only)
    r_px = cam.K[0, 0] * radius / np.sqrt(max(z * z - radius * radius, 1e-9)) * margin
    pitch = 2 * r_px / size
    t = (np.arange(size) + 0.5) * pitch - r_px
    uv = np.stack(np.meshgrid(u0 + t, v0 + t, indexing="xy"), -1)  # (size, size, 2), rows = image v
    origin, d = cam.pixel_rays(uv.reshape(-1, 2))
    oc = origin - centre
    b = d @ oc
    disc = b * b - (oc @ oc - radius * radius)
    hit = disc > 0
    s = -b[hit] - np.sqrt(disc[hit])  # the near intersection
    pts = origin + s[:, None] * d[hit]
    nrm = (pts - centre) / radius
    return hit.reshape(size, size), pts, nrm, pitch


def tangents(n: np.ndarray) -> np.ndarray:
    """Any unit tangent per normal (the material is isotropic, so which one does not matter)."""
    a = np.where(np.abs(n[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(n, a)
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def intensity_r2(f: np.ndarray, brightness: np.ndarray, bins: int = 64) -> float:
    """Share of the variance of features ``f (P, d)`` explained by brightness-quantile bins."""
    edges = np.quantile(brightness, np.linspace(0, 1, bins + 1)[1:-1])
    idx = np.searchsorted(edges, brightness)
    total = ((f - f.mean(0)) ** 2).sum()
    within = 0.0
    for k in range(bins):
        sel = f[idx == k]
        if len(sel):
            within += ((sel - sel.mean(0)) ** 2).sum()
    return float(1 - within / max(total, 1e-30))


def polar_angle(pts: np.ndarray, nrm: np.ndarray, camera_center: np.ndarray) -> np.ndarray:
    """Angle (rad) between each normal and the direction from its point to the camera."""
    w = camera_center - pts
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    return np.arccos(np.clip((w * nrm).sum(1), -1, 1))


def twin_share(f: np.ndarray, normals: np.ndarray, near_deg: tuple[float, float] = (4.0, 6.0), far_deg: float = 15.0,
               chunk: int = 1024) -> float:
    """Share of pixels with a feature twin: a pixel whose normal is more than ``far_deg`` away but
    whose feature is nearer than the mean feature distance to the pixels ``near_deg`` away.

    Measured in normal angles, not pixels, so the crop size does not change it.
    """
    ft = torch.as_tensor(f, dtype=torch.float32)
    nt = torch.as_tensor(normals, dtype=torch.float32)
    cos_far = float(np.cos(np.radians(far_deg)))
    cos_lo, cos_hi = float(np.cos(np.radians(near_deg[1]))), float(np.cos(np.radians(near_deg[0])))
    twins, counted = 0, 0
    for s in range(0, len(f), chunk):
        d = torch.cdist(ft[s:s + chunk], ft)
        c = nt[s:s + chunk] @ nt.T
        ring = (c >= cos_lo) & (c <= cos_hi)
        n_ring = ring.sum(1)
        local = torch.where(ring, d, torch.zeros(())).sum(1) / n_ring.clamp_min(1)
        far = torch.where(c < cos_far, d, torch.full((), float("inf"))).min(1).values
        ok = n_ring > 0  # pixels at the rim may lack a full ring; they still have part of one
        twins += int((far[ok] < local[ok]).sum())
        counted += int(ok.sum())
    return twins / max(counted, 1)


def to_rgb(f: np.ndarray, hit: np.ndarray) -> tuple[np.ndarray, float]:
    """PCA to 3 channels, each stretched to [0, 1] (min to max over the ball); black background."""
    pca = fit_pca(f, min(3, f.shape[1]))
    y = pca.transform(f)
    lo, hi = y.min(0), y.max(0)
    y = (y - lo) / np.maximum(hi - lo, 1e-12)
    img = np.zeros(hit.shape + (3,), np.float32)
    img[hit, : y.shape[1]] = y
    return img, float(pca.explained_variance.sum() / max(pca.total_variance, 1e-30))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="lightstage-paper")
    ap.add_argument("--sensitive", default=str(TABLE1 / "S3"), help="sensitive-branch-only model (or run folder)")
    ap.add_argument("--insensitive", default=str(TABLE1 / "I5"), help="insensitive-branch-only model (or run folder)")
    ap.add_argument("--model", default="default", help="the two-branch model")
    ap.add_argument("--size", type=int, default=128, help="crop size in pixels")
    ap.add_argument("--radius", type=float, default=50.0, help="ball radius, mm")
    ap.add_argument("--centre", type=float, nargs=3, default=None, help="ball centre, mm (default: working volume centre)")
    ap.add_argument("--rho-d", type=float, default=0.5)
    ap.add_argument("--rho-s", type=float, default=3.0)
    ap.add_argument("--alpha", type=float, default=0.15, help="GGX roughness (isotropic)")
    ap.add_argument("--out", type=Path, default=Path("docs/feature_space.png"))
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    if args.threads:
        set_threads(args.threads)
    rig = get_preset(args.preset)
    centre = np.asarray(args.centre if args.centre else rig.working_volume.mean(0), np.float64)

    sources = {"sensitive branch alone": str(resolve_model_dir(args.sensitive)),
               "insensitive branch alone": str(resolve_model_dir(args.insensitive)),
               "two-branch network": str(resolve_model_dir(args.model))}
    nets = {"sensitive branch alone": load_model(args.sensitive, rig=rig),
            "insensitive branch alone": load_model(args.insensitive, rig=rig),
            "two-branch network": load_model(args.model, rig=rig)}
    for name, want in (("sensitive branch alone", "sensitive"), ("insensitive branch alone", "insensitive"),
                       ("two-branch network", "both")):
        if nets[name].config.branch != want:
            raise SystemExit(f"{name}: expected a model with branch={want!r}, got {nets[name].config.branch!r}")

    hit, pts, nrm, pitch = ball_pixels(rig, centre, args.radius, args.size)
    P = len(pts)
    one = np.ones(P)
    ball = SurfacePoints(position=pts, normal=nrm, tangent=tangents(nrm), rho_d=args.rho_d * one,
                         rho_s=args.rho_s * one, alpha_x=args.alpha * one, alpha_y=args.alpha * one)
    polar = polar_angle(pts, nrm, rig.camera.center)
    theta = 0.0  # object frame = world frame; view specification [cos 0, sin 0]
    view = torch.tensor([np.cos(theta), np.sin(theta)], dtype=torch.float32)

    # Lumitexels are 24,576 floats each: render and measure in chunks, keep only the measurements.
    meas = {name: [] for name in nets}
    brightness = np.empty(P)
    chunk = 512
    for s in range(0, P, chunk):
        lum = render_lumitexels(ball.take(slice(s, s + chunk)), rig, theta)  # (p, L)
        brightness[s:s + chunk] = lum.sum(1)  # the full-on value (all LEDs at 1)
        x = torch.from_numpy(lum)
        with torch.inference_mode():
            for name, net in nets.items():
                m_s, m_i = net.measure(x)
                meas[name].append(torch.cat([m for m in (m_s, m_i) if m is not None], 1))
    meas = {k: torch.cat(v) for k, v in meas.items()}
    if args.threads:
        set_threads(args.threads)  # numba's OpenMP layer resets torch's thread count when it renders

    feats = {name: net.fast_features(meas[name], view).numpy() for name, net in nets.items()}
    both = nets["two-branch network"]
    for br in ("sensitive", "insensitive"):  # the shipped model's own branch codes, for the table
        feats[f"two-branch network: its {br} code"] = both.fast_features(meas["two-branch network"], view, branch=br).numpy()

    rows, results, panels = [], {}, {}
    for name, f in feats.items():
        img, explained = to_rgb(f, hit)
        r2 = intensity_r2(f, brightness)
        r2_polar = intensity_r2(f, polar)
        twins = twin_share(f, nrm)
        net = nets.get(name, both)
        card = net.card
        results[name] = {"intensity_r2": r2, "polar_r2": r2_polar, "twins": twins, "pca3_explained": explained,
                         "dims": int(f.shape[1]), "model": sources.get(name, sources["two-branch network"]),
                         "steps": (lambda st: st.get("total_with_init", st.get("total")))(card.get("steps", {})), "heldout_l_main": card.get("heldout_loss", {}).get("l_main")}
        rows.append({"features": name, "d": f.shape[1], "steps": results[name]["steps"],
                     "L_main": f"{results[name]['heldout_l_main']:.2f}" if results[name]["heldout_l_main"] else "-",
                     "intensity R^2": f"{r2:.2f}", "polar R^2": f"{r2_polar:.2f}", "twins": f"{100 * twins:.1f} %",
                     "PCA-3 variance": f"{100 * explained:.0f} %"})
        if name in nets:
            panels[name] = img

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(9.6, 4.0), dpi=110)
    for ax, (name, img) in zip(axes, panels.items()):
        r = results[name]
        ax.imshow(img, interpolation="nearest")
        ax.set_title(f"{name}\n{r['steps']:,} steps, held-out L_main {r['heldout_l_main']:.1f}\n"
                     f"twins {100 * r['twins']:.1f} %, polar R^2 {r['polar_r2']:.2f}", fontsize=9)
        ax.set_axis_off()
    fig.suptitle(f"Features of a ball with one BRDF (rho_d {args.rho_d}, rho_s {args.rho_s}, alpha {args.alpha}), "
                 "PCA to RGB", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))  # leave the top strip to the suptitle
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    plt.close(fig)

    print(f"ball: radius {args.radius} mm at {centre.tolist()}, {P:,} pixels of {args.size}x{args.size} "
          f"(pitch {pitch:.1f} full-resolution pixels), {args.preset}, turntable angle 0")
    print_table(rows, list(rows[0]))
    pixel_deg = float(np.degrees(pitch / rig.camera.K[0, 0] * np.linalg.norm(rig.camera.center - centre) / args.radius))
    print(f"one pixel spans about {pixel_deg:.1f} deg of normal at the ball's centre; wrote {args.out}")
    finish("feature_space", {"preset": args.preset, "size": args.size, "pixels": P, "radius_mm": args.radius,
                             "brdf": {"rho_d": args.rho_d, "rho_s": args.rho_s, "alpha": args.alpha},
                             "pixel_normal_deg": pixel_deg, "png": str(args.out), "results": results})


if __name__ == "__main__":
    main()
