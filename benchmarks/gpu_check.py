"""The prepared GPU check: every CUDA path of lumimvs against its CPU counterpart, in one short run.

Sections (each guarded: one that fails records its error and the others still run; the JSON is
rewritten after every section, so a run cut short keeps what it measured):

* ``render``: ``render_lumitexels_torch`` on the device against the numba kernel on the CPU (paper
  rig, 24,576 LEDs, training-distribution points): per lumitexel the max relative error (max |a - b|
  over the lumitexel's max), checked against the conditioning-aware float32 tolerance of
  ``tests/render/test_lumitexel.py`` (``max(1e-5, 2e-6 / min(alpha))``; twice it between two float32
  renderers, once each against the float64 reference on a subset), and M light evaluations/s of each;
* ``train``: steps/s of the joint phase of the paper-rig network with the trainer's own step
  (``sample_training_batch`` on the CPU, ``phase_loss``, the trainer's Adam, its CPU noise generator)
  at k = 25 and a larger k on the device and on the CPU, plus the network alone (device-resident
  batches) at k = 25 / 256 / 1024 to show how the GPU scales;
* ``features``: seconds per million feature vectors (``FeatureInference``, the shipped model) and
  per million RGB pixels (``lumimvs.features.transform.transform_measurements``, numpy in and out,
  three vectors per pixel), device against CPU, and the max |device - CPU| of the features;
* ``patchmatch_agreement``: depth maps of the torch PatchMatch on the device against the numba cost
  on the CPU on a small simulated capture (``lightstage-lite``, scale 0.03 = 123 x 90, 6 views,
  full-on + face photos, albedo-normal images, photometric + geometric pass over every view): the
  median |depth difference| (mm) and the share of pixels within 0.1 mm; the device's random numbers
  are another stream than the CPU's, so the same comparison between two CPU seeds is reported as the
  floor, and each run's median error against the ground-truth depth;
* ``patchmatch_speed``: seconds per reference view (photometric + geometric pass, the object's
  pixels) at 512 x 375 and 1024 x 750 on synthetic C = 4 images (the textured sphere of
  ``benchmarks/mvs_speed.py``), the torch cost on the device at several ``chunk_size`` against the
  numba cost on the CPU.

Run on a GPU machine (CUDA torch installed in the environment)::

    python benchmarks/gpu_check.py                        # --device auto: cuda if available
    python benchmarks/gpu_check.py --device cpu --quick   # a dry run of every path on the CPU

``--budget-s`` (default 270) stops starting sections (and optional rows) once that much wall time
has passed since start; ``--hard-s`` (default budget + 20) interrupts the running section. The
record goes to ``benchmarks/results/gpu_check.json`` (``gpu_check-quick.json`` with ``--quick``,
``--out`` to choose); the last line printed is the same JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _common import RESULTS, best_time, machine, print_table  # noqa: E402

# sizes per mode: "full" for the GPU machine, "quick" for a CPU dry run (< 3 min on 2 cores),
# "tiny" for the test (every path, smallest sizes)
SIZES = {
    "full": dict(render_dev=16384, render_cpu=8000, render_agree=2048, render_ref=32, render_reps=3,
                 train_k=(25, 256), train_dev_steps=(300, 100), train_cpu_steps=(20, 5), train_warmup=10,
                 train_net_k=(25, 256, 1024), train_net_steps=200,
                 feat_dev=2**20, feat_cpu=2**16, feat_px_dev=2**18, feat_px_cpu=2**14, feat_big_batch=65536,
                 agree_block=None,
                 pm_scales=(0.125, 0.25), pm_block=None, pm_dev_chunks={0.125: (512, 8192, 65536), 0.25: (65536,)}),
    "quick": dict(render_dev=400, render_cpu=2000, render_agree=256, render_ref=16, render_reps=2,
                  train_k=(25, 256), train_dev_steps=(20, 4), train_cpu_steps=(5, 2), train_warmup=2,
                  train_net_k=(25, 256), train_net_steps=5,
                  feat_dev=2**14, feat_cpu=2**14, feat_px_dev=2**12, feat_px_cpu=2**12, feat_big_batch=8192,
                  agree_block=(12, 16),
                  pm_scales=(0.125, 0.25), pm_block=(8, 12), pm_dev_chunks={0.125: (512,), 0.25: (512,)}),
    "tiny": dict(render_dev=64, render_cpu=256, render_agree=64, render_ref=4, render_reps=1,
                 train_k=(25, 64), train_dev_steps=(3, 2), train_cpu_steps=(2, 1), train_warmup=1,
                 train_net_k=(25,), train_net_steps=2,
                 feat_dev=2**12, feat_cpu=2**12, feat_px_dev=2**10, feat_px_cpu=2**10, feat_big_batch=2048,
                 agree_block=(6, 8),
                 pm_scales=(0.0625,), pm_block=(4, 6), pm_dev_chunks={0.0625: (512,)}),
}
SECTIONS = ("render", "train", "features", "patchmatch_agreement", "patchmatch_speed")
AGREE_MM = 0.1


class HardTimeout(BaseException):
    """The ``--hard-s`` alarm (a BaseException, so no ``except Exception`` in library code swallows it)."""


class Ctx:
    def __init__(self, args, dev: torch.device, t0: float):
        self.args, self.dev, self.t0 = args, dev, t0
        self.mode = "tiny" if args.tiny else ("quick" if args.quick else "full")
        self.size = SIZES[self.mode]
        self.cpu = torch.device("cpu")

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def left(self) -> float:
        return self.args.budget_s - self.elapsed()

    def sync(self, dev=None):
        if (dev or self.dev).type == "cuda":
            torch.cuda.synchronize()


def finite_or_none(x):
    """JSON-safe: non-finite floats become None (the JSON standard has no NaN)."""
    if isinstance(x, dict):
        return {k: finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_or_none(v) for v in x]
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_record(path: Path, record: dict) -> None:
    """Write the record atomically (a temporary file in the same folder, renamed onto ``path``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(finite_or_none(record), f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def timed(ctx: Ctx, fn, reps: int, dev=None) -> float:
    """Best wall time of ``fn()`` over ``reps`` runs, synchronised before and after on CUDA."""
    def run():
        fn()
        ctx.sync(dev)

    ctx.sync(dev)
    return best_time(run, reps)


# ------------------------------------------------------------------------------------ render
def conditioning_tolerance(points) -> np.ndarray:
    """Per-point tolerance of a float32 lumitexel against float64, relative to its maximum: the GGX
    lobe's sensitivity grows as 1 / alpha (the rule of ``tests/render/test_lumitexel.py``)."""
    return np.maximum(1e-5, 2e-6 / np.minimum(points.alpha_x, points.alpha_y))


def rel_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-point max |a - b| over the reference lumitexel's max (``(P, L)`` arrays)."""
    scale = np.abs(b).max(axis=1)
    return np.abs(a - b).max(axis=1) / np.where(scale > 0, scale, 1.0)


def section_render(ctx: Ctx):
    from lumimvs.render import render_lumitexels, render_lumitexels_torch
    from lumimvs.render.sampling import sample_points
    from lumimvs.rig import get_preset

    s, dev = ctx.size, ctx.dev
    rig = get_preset("lightstage-paper")
    L = rig.n_leds
    n = max(s["render_dev"], s["render_cpu"], s["render_agree"])
    rng = np.random.default_rng(0)
    pts = sample_points(rng, n, rig)
    theta = rng.uniform(0, 2 * np.pi, n)
    take = lambda m: (pts.take(np.arange(m)), theta[:m])  # noqa: E731
    p4, t4 = take(4)
    render_lumitexels(p4, rig, t4)  # JIT (or load the cache) outside the timing
    render_lumitexels_torch(p4, rig, t4, device=dev)
    ctx.sync()

    # agreement: the device's float32 against the CPU kernel's float32, and both against float64
    pa, ta = take(s["render_agree"])
    cpu = render_lumitexels(pa, rig, ta)
    on_dev = render_lumitexels_torch(pa, rig, ta, device=dev)[:, 0].cpu().numpy()
    tol = conditioning_tolerance(pa)
    err = rel_error(on_dev, cpu)
    lit = np.abs(cpu).max(axis=1) > 0
    pr, tr = take(s["render_ref"])
    ref = render_lumitexels(pr, rig, tr, backend="reference")
    tol_r = conditioning_tolerance(pr)
    err_dev64, err_cpu64 = rel_error(on_dev[:len(ref)], ref), rel_error(cpu[:len(ref)], ref)

    # throughput
    pd, td = take(s["render_dev"])
    pc, tc = take(s["render_cpu"])
    out = np.empty((len(pc), 1, L), np.float32)
    reps = s["render_reps"]
    t_dev = timed(ctx, lambda: render_lumitexels_torch(pd, rig, td, device=dev), reps)
    t_cpu = timed(ctx, lambda: render_lumitexels(pc, rig, tc, out=out), reps, ctx.cpu)
    dev_rate, cpu_rate = len(pd) * L / t_dev, len(pc) * L / t_cpu
    big = None
    if dev.type == "cuda" and ctx.left() > 30:  # larger chunks than the default 2^24 point-LED pairs
        t_big = timed(ctx, lambda: render_lumitexels_torch(pd, rig, td, device=dev, chunk_evals=2**26), reps)
        big = len(pd) * L / t_big
    res = {
        "leds": L, "points_device": len(pd), "points_cpu": len(pc),
        "device_M_evals_per_s": dev_rate / 1e6, "cpu_M_evals_per_s": cpu_rate / 1e6,
        "device_over_cpu": dev_rate / cpu_rate,
        "device_M_evals_per_s_chunk_2e26": None if big is None else big / 1e6,
        "agreement": {
            "points": len(pa), "lit_points": int(lit.sum()), "max_rel_err": float(err.max()),
            "median_rel_err": float(np.median(err[lit])) if lit.any() else 0.0,
            "max_err_over_tol": float((err / (2 * tol)).max()), "tolerance": "2 x max(1e-5, 2e-6 / min(alpha))",
            "within_tol_share": float((err <= 2 * tol).mean()), "pass": bool(np.all(err <= 2 * tol)),
        },
        "vs_float64_reference": {
            "points": len(pr), "device_max_rel_err": float(err_dev64.max()), "cpu_max_rel_err": float(err_cpu64.max()),
            "device_max_err_over_tol": float((err_dev64 / tol_r).max()),
            "cpu_max_err_over_tol": float((err_cpu64 / tol_r).max()),
            "pass": bool(np.all(err_dev64 <= tol_r) and np.all(err_cpu64 <= tol_r)),
        },
    }
    rows = [{"renderer": f"torch eager on {dev}", "points": len(pd), "M evals/s": f"{dev_rate / 1e6:.1f}",
             "x numba CPU": f"{dev_rate / cpu_rate:.2f}"}]
    if big is not None:
        rows.append({"renderer": f"torch eager on {dev}, chunk_evals 2^26", "points": len(pd),
                     "M evals/s": f"{big / 1e6:.1f}", "x numba CPU": f"{big / cpu_rate:.2f}"})
    rows.append({"renderer": f"numba kernel on the CPU ({_numba_threads()} threads)", "points": len(pc),
                 "M evals/s": f"{cpu_rate / 1e6:.1f}", "x numba CPU": "1.00"})
    a = res["agreement"]
    rows.append({"renderer": f"agreement, {len(pa)} points: max rel err {a['max_rel_err']:.2e}, "
                             f"max err / tol {a['max_err_over_tol']:.2f}, pass {a['pass']}"})
    return res, rows, ["renderer", "points", "M evals/s", "x numba CPU"]


def _numba_threads() -> int:
    import numba

    return numba.get_num_threads()


# ------------------------------------------------------------------------------------ train
def section_train(ctx: Ctx):
    from lumimvs.model import FeatureNet, NetworkConfig
    from lumimvs.render.sampling import sample_training_batch
    from lumimvs.rig import get_preset
    from lumimvs.train.config import TrainConfig
    from lumimvs.train.loop import make_optimizer, phase_loss, phase_params

    s = ctx.size
    rig = get_preset("lightstage-paper")
    L = rig.n_leds
    sample_training_batch(rig, 2, np.random.default_rng(0))  # JIT outside the timing

    def run(device, k, steps, render=True):
        cfg = TrainConfig(rig=rig.name, k=k)
        torch.manual_seed(0)
        net = FeatureNet(NetworkConfig(n_leds=L)).to(device).train()
        gen = torch.Generator(device="cpu")  # the trainer's noise generator (lumimvs.train.distributed.seeded_generators)
        gen.manual_seed(0)
        net.set_generator(gen)
        opt = make_optimizer(phase_params(net, "joint"), cfg.lr)
        rng = np.random.default_rng(0)
        buf = np.empty((2 * k, 1, L), np.float32)
        pre = None
        if not render:  # the network alone: batches already on the device
            pre = []
            for _ in range(4):
                b = sample_training_batch(rig, k, rng)
                pre.append((torch.from_numpy(b.lumitexels).to(device), torch.from_numpy(b.view_spec).to(device)))
        warm = s["train_warmup"]
        t_render = t_step = 0.0
        losses = []
        for i in range(warm + steps):
            if i == warm:
                ctx.sync(device)
                t_render = t_step = 0.0
                wall0 = time.perf_counter()
            t0 = time.perf_counter()
            if render:
                batch = sample_training_batch(rig, k, rng, out=buf)
                x_np, v_np = batch.lumitexels, batch.view_spec
            t1 = time.perf_counter()
            if render:  # as the trainer: from numpy, to the device
                x, v = torch.from_numpy(x_np).to(device), torch.from_numpy(v_np).to(device)
            else:
                x, v = pre[i % len(pre)]
            loss, _ = phase_loss(net, "joint", x, v, cfg)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(loss.item())  # as the trainer (a synchronisation per step)
            t2 = time.perf_counter()
            if i >= warm:
                t_render += t1 - t0
                t_step += t2 - t1
        wall = time.perf_counter() - wall0
        fused = bool(opt.param_groups[0].get("fused"))
        return {"device": str(device), "k": k, "steps": steps, "renders": render, "steps_per_s": steps / wall,
                "ms_per_step": 1e3 * wall / steps, "render_ms": 1e3 * t_render / steps,
                "step_ms": 1e3 * t_step / steps, "fused_adam": fused,
                "losses_finite": bool(np.all(np.isfinite(losses))), "last_loss": float(losses[-1])}

    runs = []
    for k, nd, nc in zip(s["train_k"], s["train_dev_steps"], s["train_cpu_steps"]):
        if runs and ctx.left() < 20:
            break
        runs.append(run(ctx.dev, k, nd))
        if ctx.dev.type != "cpu":  # on a dry run the device run is the CPU run
            runs.append(run(ctx.cpu, k, nc))
    for k in s["train_net_k"]:
        if ctx.left() < 20:
            break
        runs.append(run(ctx.dev, k, s["train_net_steps"], render=False))

    def find(device, k, render=True):
        for r in runs:
            if r["device"] == str(device) and r["k"] == k and r["renders"] == render:
                return r
        return None

    k0 = s["train_k"][0]
    d25, c25 = find(ctx.dev, k0), find(ctx.cpu, k0)
    res = {"phase": "joint", "leds": L, "runs": runs,
           "device_steps_per_s_k25": d25["steps_per_s"], "cpu_steps_per_s_k25": c25["steps_per_s"],
           "device_over_cpu_k25": d25["steps_per_s"] / c25["steps_per_s"],
           "all_losses_finite": all(r["losses_finite"] for r in runs)}
    kb = s["train_k"][1]
    db, cb = find(ctx.dev, kb), find(ctx.cpu, kb)
    if db and cb:
        res.update({"k_large": kb, "device_steps_per_s_k_large": db["steps_per_s"],
                    "cpu_steps_per_s_k_large": cb["steps_per_s"],
                    "device_pairs_per_s_k_large": db["steps_per_s"] * kb})
    rows = [{"device": r["device"], "k": r["k"], "what": "trainer step (CPU render)" if r["renders"] else "network alone",
             "steps": r["steps"], "steps/s": f"{r['steps_per_s']:.1f}", "render ms": f"{r['render_ms']:.2f}",
             "step ms": f"{r['step_ms']:.2f}", "fused Adam": r["fused_adam"]} for r in runs]
    return res, rows, ["device", "k", "what", "steps", "steps/s", "render ms", "step ms", "fused Adam"]


# ------------------------------------------------------------------------------------ features
def section_features(ctx: Ctx):
    from lumimvs.features.transform import FeatureConfig, transform_measurements
    from lumimvs.model import load_model
    from lumimvs.model.inference import DEFAULT_BATCH, FeatureInference

    s = ctx.size
    g = torch.Generator().manual_seed(0)
    rows, res = [], {"model": "default"}
    feats = {}
    cfg_batch = FeatureConfig().batch
    # on a dry run the device is the CPU: the same path twice would say nothing, so it runs once
    devices = [ctx.dev] if ctx.dev.type == "cpu" else [ctx.dev, ctx.cpu]
    for device in devices:
        key = "device" if device == ctx.dev else "cpu"
        net = load_model("default").to(device).eval()
        c = net.config
        n = s["feat_dev"] if key == "device" else s["feat_cpu"]
        meas = torch.rand(n, c.n_measurements, generator=g) / c.n_leds ** 0.5  # the scale of real measurements
        ms, mi = net.split_measurements(meas.to(device))
        view = torch.tensor([0.6, 0.8], device=device)
        for batch in ([DEFAULT_BATCH, s["feat_big_batch"]] if device.type == "cuda" else [DEFAULT_BATCH]):
            fast = FeatureInference(net, batch=batch)
            out = torch.empty(n, c.out_dim(), device=device)
            fast.features_from_measurements(ms[:batch], mi[:batch], view, out=out[:batch])  # warm-up
            t = timed(ctx, lambda: fast.features_from_measurements(ms, mi, view, out=out), 2, device)
            spm = t * 2**20 / n
            res[f"{key}_s_per_million_features" + ("" if batch == DEFAULT_BATCH else f"_batch_{batch}")] = spm
            rows.append({"device": str(device), "what": f"FeatureInference, batch {batch}", "vectors": n,
                         "s per million": f"{spm:.3f}"})
        feats[key] = out[:4096].cpu().clone()
        # the pipeline's call: numpy (N, 3, m) in, numpy (N, 3 d) out, FeatureConfig.batch rows per call
        npx = s["feat_px_dev"] if key == "device" else s["feat_px_cpu"]
        rgb = (np.random.default_rng(0).random((npx, 3, c.n_measurements), dtype=np.float32) / c.n_leds ** 0.5)
        vs = np.array([0.6, 0.8])
        transform_measurements(net, rgb[:64], vs, cfg_batch, device)  # warm-up
        t = timed(ctx, lambda: transform_measurements(net, rgb, vs, cfg_batch, device), 1, device)
        spp = t * 1e6 / npx
        res[f"{key}_s_per_million_pixels"] = spp
        rows.append({"device": str(device), "what": f"transform_measurements (RGB pixels), batch {cfg_batch}",
                     "vectors": 3 * npx, "s per million": f"{spp:.3f} (pixels)"})
    if "cpu" in feats:
        res["max_abs_diff_device_cpu"] = float((feats["device"] - feats["cpu"]).abs().max())
        res["device_over_cpu"] = res["cpu_s_per_million_features"] / res["device_s_per_million_features"]
    else:  # dry run on the CPU: the device is the CPU
        res["cpu_s_per_million_features"] = res["device_s_per_million_features"]
        res["cpu_s_per_million_pixels"] = res["device_s_per_million_pixels"]
        res["max_abs_diff_device_cpu"] = 0.0
        res["device_over_cpu"] = 1.0
    return res, rows, ["device", "what", "vectors", "s per million"]


# ------------------------------------------------------------------------------------ patchmatch
def _small_capture(tmp: Path):
    """The small simulated capture (``lumimvs simulate --rig lightstage-lite --scale 0.03 --views 6
    --patterns fullon,faces``) as oracle images: ``(images, masks, K, cams, gt_depths, name)``.

    The oracle (``lumimvs.baselines.oracle``: textured, view-invariant channels from the ground
    truth) lets PatchMatch converge at this size (median error ~0.5 mm; the albedo-normal images
    of the textureless blob leave it at ~10 mm, where two runs differ by their random search more
    than by anything the device does)."""
    from lumimvs.capture.format import load_capture
    from lumimvs.capture.simulate import SimulateConfig
    from lumimvs.capture.simulate import run as simulate
    from lumimvs.features.transform import FeatureConfig
    from lumimvs.features.transform import run as run_features
    from lumimvs.pipeline import cams_from_object, load_feature_maps

    cap_dir, rec = tmp / "capture", tmp / "rec"
    simulate(SimulateConfig(rig="lightstage-lite", scale=0.03, views=6, patterns=("fullon", "faces")), cap_dir,
             progress=False)
    cap = load_capture(cap_dir)
    run_features(FeatureConfig(method="oracle", device="cpu"), cap_dir, rec, progress=False)
    images, masks = load_feature_maps(rec, cap.num_views, "cpu")
    gt = [np.load(cap_dir / "gt" / "views" / f"{v:02d}" / "depth.npy") for v in range(cap.num_views)]
    return images, masks, cap.rig.camera.K, cams_from_object(cap), gt, "simulated glossy-blob, lightstage-lite, oracle images"


def _synthetic_capture():
    """Fallback when the simulator cannot run: the textured sphere of mvs_speed.py at 123 x 90."""
    from mvs_speed import scene

    K, cams, imgs, depths, _ = scene(4, "cpu", scale=0.03)
    masks = [d > 0 for d in depths]
    return imgs, masks, K, cams, [d.numpy() for d in depths], "synthetic textured sphere (mvs_speed.py), 123 x 90"


def _centre_block(mask: torch.Tensor, bh: int, bw: int) -> torch.Tensor:
    """``mask`` restricted to a bh x bw block at the centre of its pixels."""
    ys, xs = torch.nonzero(mask, as_tuple=True)
    cy, cx = int(ys.float().median()), int(xs.float().median())
    out = torch.zeros_like(mask)
    out[max(cy - bh // 2, 0):cy - bh // 2 + bh, max(cx - bw // 2, 0):cx - bw // 2 + bw] = True
    return out & mask


def _compare(a: np.ndarray, b: np.ndarray) -> dict:
    """Depth maps ``a`` vs ``b`` (0 = no estimate): over the pixels both estimate, the median
    |difference| and the share within AGREE_MM; and the share of pixels either estimates that both do."""
    both, either = (a > 0) & (b > 0), (a > 0) | (b > 0)
    d = np.abs(a - b)[both]
    return {"pixels_both": int(both.sum()), "pixels_either": int(either.sum()),
            "both_over_either": float(both.sum() / max(either.sum(), 1)),
            "median_abs_diff_mm": float(np.median(d)) if d.size else None,
            "share_within_0.1mm": float((d <= AGREE_MM).mean()) if d.size else None,
            "p90_abs_diff_mm": float(np.percentile(d, 90)) if d.size else None}


def _gt_error(a: np.ndarray, gt: np.ndarray) -> float | None:
    ok = (a > 0) & (gt > 0)
    return float(np.median(np.abs(a - gt)[ok])) if ok.any() else None


def section_patchmatch_agreement(ctx: Ctx):
    import dataclasses

    from lumimvs.mvs import PatchMatchConfig, run_patchmatch, run_patchmatch_all
    from lumimvs.pipeline import resolve_patchmatch

    s = ctx.size
    res = {}
    tmp = Path(tempfile.mkdtemp(prefix="lumimvs_gpu_check_"))
    try:
        try:
            images, masks, K, cams, gt, scene_name = _small_capture(tmp)
        except Exception as e:  # noqa: BLE001 - record it, measure on the fallback scene
            res["capture_error"] = f"{type(e).__name__}: {e}"
            images, masks, K, cams, gt, scene_name = _synthetic_capture()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    V = len(images)
    C, H, W = images[0].shape
    base = resolve_patchmatch(PatchMatchConfig(), "oracle")  # as lumimvs reconstruct --method oracle
    block = s["agree_block"]
    views = list(range(V))
    if block is not None:  # dry run: the photometric pass of view 0 on a block of its pixels
        views = [0]
        masks = list(masks)
        masks[0] = _centre_block(masks[0], *block)

    def depths(device, backend, seed, chunk):
        cfg = dataclasses.replace(base, backend=backend, seed=seed, chunk_size=chunk)
        imgs = [im.to(device) for im in images]
        ms = [m.to(device) for m in masks]
        ctx.sync(device)
        t0 = time.perf_counter()
        if block is None:
            out = run_patchmatch_all(imgs, K, cams, cfg, ms)
        else:
            out = {0: run_patchmatch(imgs, K, cams, 0, None, cfg, ms)}
        ctx.sync(device)
        t = time.perf_counter() - t0
        first = out[views[0]]
        return np.stack([out[v].depth.cpu().numpy() for v in views]), t, (first.depth.cpu(), first.normal.cpu())

    def cost_agreement(depth, normal) -> dict:
        """The photometric cost of the same hypotheses (the CPU run's final maps of the first
        reference view) by the torch cost on the device and the numba cost on the CPU: the
        arithmetic alone, without the random search."""
        from lumimvs.mvs.patchmatch import _Context, hypothesis_costs, select_source_views

        v = views[0]
        src = select_source_views(cams, v, base.num_source_views, base.min_triangulation_angle)
        y, x = torch.nonzero(depth > 0, as_tuple=True)
        costs = {}
        for device, backend in ((ctx.cpu, "numba"), (ctx.dev, "torch")):
            cfg = dataclasses.replace(base, backend=backend, chunk_size=chunk_dev if device == ctx.dev else 512)
            with torch.no_grad():
                c = _Context([im.to(device) for im in images], K, cams, v, src, cfg, [m.to(device) for m in masks])
                costs[backend] = hypothesis_costs(c, y.to(device), x.to(device), depth[y, x].to(device),
                                                  normal[:, y, x].T.contiguous().to(device)).cpu().numpy()
        d = np.abs(costs["torch"] - costs["numba"])
        return {"hypotheses": int(d.size), "max_abs_cost_diff": float(d.max()) if d.size else None,
                "p99_abs_cost_diff": float(np.percentile(d, 99)) if d.size else None,
                "median_cost": float(np.median(costs["numba"])) if d.size else None}

    chunk_dev = 16384 if ctx.dev.type == "cuda" else 512
    for device, backend in ((ctx.cpu, "numba"), (ctx.dev, "torch")):  # warm-up: numba's cache, CUDA kernels
        warm = list(masks)
        warm[0] = _centre_block(masks[0], 2, 2)
        run_patchmatch([im.to(device) for im in images], K, cams, 0, None,
                       dataclasses.replace(base, backend=backend), [m.to(device) for m in warm])
    cpu0, t_cpu0, (d_first, n_first) = depths(ctx.cpu, "numba", 0, 512)
    dev0, t_dev0, _ = depths(ctx.dev, "torch", 0, chunk_dev)
    res.update({"scene": scene_name, "views": V, "reference_views": views, "width": W, "height": H, "channels": C,
                "object_pixels": int(sum(int(masks[v].sum()) for v in views)),
                "passes": "photometric + geometric, every view" if block is None else
                          f"photometric, view 0, a {block[0]} x {block[1]} block",
                "device_backend": "torch", "device_chunk_size": chunk_dev, "cpu_backend": "numba",
                "device_s": t_dev0, "cpu_s": t_cpu0, "device_vs_cpu": _compare(dev0, cpu0)})
    try:
        res["cost_device_vs_cpu"] = cost_agreement(d_first, n_first)
    except Exception as e:  # noqa: BLE001 - the depth comparison above stands on its own
        res["cost_device_vs_cpu"] = {"error": f"{type(e).__name__}: {e}"}
    if ctx.left() > 20:
        cpu1, _, _ = depths(ctx.cpu, "numba", 1, 512)
        res["floor_cpu_seed0_vs_seed1"] = _compare(cpu1, cpu0)
    gt_v = np.stack([gt[v] for v in views])
    res["median_abs_err_vs_gt_mm"] = {"device": _gt_error(dev0, gt_v), "cpu": _gt_error(cpu0, gt_v)}
    r = res["device_vs_cpu"]
    res["median_abs_depth_diff_mm"] = r["median_abs_diff_mm"]
    res["share_within_0.1mm"] = r["share_within_0.1mm"]
    rows = [{"compare": f"torch on {ctx.dev} vs numba on the CPU (seed 0)", **_fmt(r)}]
    if "floor_cpu_seed0_vs_seed1" in res:
        rows.append({"compare": "floor: numba seed 1 vs seed 0 (CPU)", **_fmt(res["floor_cpu_seed0_vs_seed1"])})
    cc = res["cost_device_vs_cpu"]
    if "error" not in cc:
        rows.append({"compare": f"cost of the same {cc['hypotheses']} hypotheses, view {views[0]}: max |d cost| "
                                f"{_f(cc['max_abs_cost_diff'], '{:.2e}')} (median cost {_f(cc['median_cost'])})"})
    g = res["median_abs_err_vs_gt_mm"]
    rows.append({"compare": f"vs ground truth: median |err| device {_f(g['device'])} mm, CPU {_f(g['cpu'])} mm; "
                            f"{t_dev0:.1f} s on {ctx.dev}, {t_cpu0:.1f} s on the CPU"})
    return res, rows, ["compare", "pixels both", "median |d| mm", "within 0.1 mm", "p90 mm", "both / either"]


def _f(x, fmt="{:.3f}"):
    return "-" if x is None else fmt.format(x)


def _fmt(r: dict) -> dict:
    return {"pixels both": r["pixels_both"], "median |d| mm": _f(r["median_abs_diff_mm"], "{:.4f}"),
            "within 0.1 mm": _f(r["share_within_0.1mm"], "{:.1%}"), "p90 mm": _f(r["p90_abs_diff_mm"]),
            "both / either": _f(r["both_over_either"], "{:.1%}")}


def section_patchmatch_speed(ctx: Ctx):
    from mvs_speed import block_mask, scene

    from lumimvs.mvs import PatchMatchConfig, run_patchmatch, select_source_views

    s = ctx.size
    rows, runs = [], []
    res = {"images": "synthetic: the textured sphere of benchmarks/mvs_speed.py, C = 4, 24 views",
           "passes": "photometric + geometric (ground-truth source depths), reference view 0",
           "extrapolated": s["pm_block"] is not None}

    def time_view(device, cfg, imgs, depths, K, cams, mask):
        src = select_source_views(cams, 0, cfg.num_source_views)
        ms = [torch.ones_like(mask)] * len(imgs)
        ms[0] = mask

        def run():
            r = run_patchmatch(imgs, K, cams, 0, src, cfg, ms, apply_filter=False)
            run_patchmatch(imgs, K, cams, 0, src, cfg, ms, init=(r.depth, r.normal), source_depths=depths)

        warm = [torch.ones_like(mask)] * len(imgs)  # warm-up: kernels, allocations, numba's cache
        warm[0] = block_mask(tuple(mask.shape), 2, 2, mask.device)
        run_patchmatch(imgs, K, cams, 0, src, cfg, warm, apply_filter=False)
        return timed(ctx, run, 1, device)

    for scale in s["pm_scales"]:
        if runs and ctx.left() < 40:
            res["skipped"] = f"scale {scale} and later: budget"
            break
        K, cams, imgs_cpu, depths_cpu, shape = scene(4, "cpu", scale)
        H, W = shape
        obj = depths_cpu[0] > 0
        obj_px = int(obj.sum())
        if s["pm_block"] is None:
            mask_cpu, px = obj, obj_px
        else:
            mask_cpu = block_mask(shape, *s["pm_block"], "cpu") & obj
            px = int(mask_cpu.sum())
        targets = [(ctx.dev, "torch", c) for c in s["pm_dev_chunks"][scale]] + [(ctx.cpu, "numba", 512)]
        for device, backend, chunk in targets:
            if runs and ctx.left() < 15:
                res.setdefault("skipped_rows", []).append(f"{W}x{H} {device} chunk {chunk}: budget")
                continue
            imgs = [i.to(device) for i in imgs_cpu]
            depths = [d.to(device) for d in depths_cpu]
            cfg = PatchMatchConfig(backend=backend, chunk_size=chunk)
            t = time_view(device, cfg, imgs, depths, K, cams, mask_cpu.to(device))
            per_view = t * obj_px / px
            runs.append({"device": str(device), "backend": backend, "chunk_size": chunk, "width": W, "height": H,
                         "timed_pixels": px, "object_pixels": obj_px, "s": t, "s_per_view": per_view})
            rows.append({"size": f"{W} x {H}", "device": str(device), "backend": backend, "chunk": chunk,
                         "px timed": px, "s": f"{t:.2f}", "s per view": f"{per_view:.2f}"})
            del imgs, depths
            if device.type == "cuda":
                torch.cuda.empty_cache()
    res["runs"] = runs
    for r in runs:  # headline figures: the torch cost on the device (best chunk size), the numba cost on the CPU
        key = f"{'cpu' if r['backend'] == 'numba' else 'device'}_s_per_view_{r['width']}x{r['height']}"
        res[key] = min(res.get(key, math.inf), r["s_per_view"])
    return res, rows, ["size", "device", "backend", "chunk", "px timed", "s", "s per view"]


# ------------------------------------------------------------------------------------ driver
def environment(dev: torch.device) -> dict:
    import numba

    env = {"device": str(dev), "torch": torch.__version__, "cuda": torch.version.cuda,
           "cuda_available": torch.cuda.is_available(), "numba": numba.__version__, "numpy": np.__version__,
           "numba_threads": numba.get_num_threads(), "torch_threads": torch.get_num_threads(),
           "cpu_count": os.cpu_count(), "host": platform.node(), "float32_matmul_precision":
           torch.get_float32_matmul_precision(), "allow_tf32_matmul": torch.backends.cuda.matmul.allow_tf32,
           "allow_tf32_cudnn": torch.backends.cudnn.allow_tf32}
    if dev.type == "cuda":
        t0 = time.perf_counter()
        torch.zeros(1, device=dev)
        torch.cuda.synchronize()
        p = torch.cuda.get_device_properties(dev)
        env.update({"cuda_init_s": time.perf_counter() - t0, "device_name": p.name,
                    "device_capability": f"{p.major}.{p.minor}", "device_memory_gb": p.total_memory / 2**30,
                    "multiprocessors": p.multi_processor_count, "cudnn": torch.backends.cudnn.version()})
    else:
        env["device_name"] = f"CPU ({platform.processor() or platform.machine()})"
    return env


def main(argv=None) -> int:
    t_start = time.perf_counter()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="auto", choices=["auto", "cuda", "cpu"],
                    help="where the torch paths run (auto: cuda if available); the baselines always run on the CPU")
    ap.add_argument("--quick", action="store_true", help="small sizes: a dry run (under ~3 min on 2 CPU cores)")
    ap.add_argument("--tiny", action="store_true", help="the smallest sizes (the test)")
    ap.add_argument("--budget-s", type=float, default=270.0,
                    help="no section (or optional row) starts after this many seconds since start")
    ap.add_argument("--hard-s", type=float, default=None,
                    help="interrupt the running section after this many seconds (default: budget + 20)")
    ap.add_argument("--threads", type=int, default=None,
                    help="CPU threads of torch and numba (default: theirs, all cores); 1 on a busy shared machine")
    ap.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated, of {', '.join(SECTIONS)}")
    ap.add_argument("--out", type=Path, default=None,
                    help="JSON path (default benchmarks/results/gpu_check.json, gpu_check-quick.json with --quick/--tiny)")
    args = ap.parse_args(argv)
    sys.stdout.reconfigure(line_buffering=True)
    if args.threads:
        import numba

        torch.set_num_threads(args.threads)
        numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    chosen = [x.strip() for x in args.sections.split(",") if x.strip()]
    unknown = sorted(set(chosen) - set(SECTIONS))
    if unknown:
        ap.error(f"unknown sections {unknown}; choose from {', '.join(SECTIONS)}")
    if args.device == "cuda" and not torch.cuda.is_available():
        ap.error("--device cuda: torch sees no CUDA device (torch " + torch.__version__ + ")")
    dev = torch.device("cuda" if args.device == "cuda" or (args.device == "auto" and torch.cuda.is_available()) else "cpu")
    out_path = args.out or RESULTS / ("gpu_check-quick.json" if (args.quick or args.tiny) else "gpu_check.json")
    ctx = Ctx(args, dev, t_start)
    hard = args.hard_s if args.hard_s is not None else args.budget_s + 20

    def alarm(signum, frame):
        raise HardTimeout(f"hard limit of {hard:.0f} s reached")

    if hasattr(signal, "SIGALRM"):
        signal.signal(signal.SIGALRM, alarm)
        signal.setitimer(signal.ITIMER_REAL, max(hard - ctx.elapsed(), 1.0))
    record = {"name": "gpu_check", "mode": ctx.mode, "quick": args.quick or args.tiny, "budget_s": args.budget_s,
              "hard_s": hard, "sections_run": chosen}
    try:
        record["environment"] = environment(dev)
    except Exception as e:  # noqa: BLE001 - a broken CUDA set-up still leaves a record
        record["environment"] = {"device": str(dev), "error": f"{type(e).__name__}: {e}"}
    env = record["environment"]
    print(f"gpu_check ({ctx.mode}): device {dev} ({env.get('device_name')}), torch {torch.__version__}, "
          f"CUDA {torch.version.cuda}, numba threads {env.get('numba_threads')}, budget {args.budget_s:.0f} s")
    record["sections"] = sections = {}
    funcs = {"render": section_render, "train": section_train, "features": section_features,
             "patchmatch_agreement": section_patchmatch_agreement, "patchmatch_speed": section_patchmatch_speed}
    for name in SECTIONS:
        if name not in chosen:
            continue
        if ctx.left() <= 0:
            sections[name] = {"ok": False, "skipped": f"budget of {args.budget_s:.0f} s spent"}
            print(f"\n## {name}: skipped (budget)")
            continue
        t0 = time.perf_counter()
        if dev.type == "cuda":
            torch.cuda.reset_peak_memory_stats()
        entry: dict = {}
        try:
            res, rows, cols = funcs[name](ctx)
            entry = {"ok": True, "results": res}
            print(f"\n## {name} ({time.perf_counter() - t0:.1f} s)")
            print_table(rows, cols)
        except (Exception, HardTimeout) as e:  # noqa: BLE001 - one failing section must not cost the others
            entry = {"ok": False, "error": f"{type(e).__name__}: {e}",
                     "traceback": traceback.format_exc(limit=8)[-3000:]}
            print(f"\n## {name}: FAILED after {time.perf_counter() - t0:.1f} s: {entry['error']}")
            print(entry["traceback"], file=sys.stderr)
        entry["wall_s"] = time.perf_counter() - t0
        if dev.type == "cuda":
            try:
                entry["peak_gpu_memory_gb"] = torch.cuda.max_memory_allocated() / 2**30
                torch.cuda.empty_cache()
            except Exception as e:  # noqa: BLE001
                entry["peak_gpu_memory_gb_error"] = str(e)
        sections[name] = entry
        record["wall_s"] = ctx.elapsed()
        write_record(out_path, {**record, "complete": False})  # a run cut short keeps what it measured
    if hasattr(signal, "SIGALRM"):
        signal.setitimer(signal.ITIMER_REAL, 0)
    record.update({"wall_s": ctx.elapsed(), "complete": True, "all_ok": all(s.get("ok") for s in sections.values()),
                   "machine": machine(), "date": time.strftime("%Y-%m-%d"), "json": str(out_path)})
    write_record(out_path, record)
    print(f"\n{len([s for s in sections.values() if s.get('ok')])} of {len(sections)} sections ok in "
          f"{record['wall_s']:.0f} s; wrote {out_path}")
    print(json.dumps(finite_or_none(record)))
    return 0 if record["all_ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
