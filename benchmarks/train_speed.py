"""Training steps per second at k = 25 on the paper rig (rendering + network + Adam), and where the time goes.

Runs the trainer's own step (``lumimvs.train.loop``: ``sample_training_batch``, ``phase_loss``,
``make_optimizer``) for each phase and reports steps/s, the share of time spent rendering the
training lumitexels, and the split of the rest into forward, backward and optimiser. The schedule
figure weights the phases like the paper's 100K + 100K + 300K. Target (issue 3): >= 40 steps/s on a
2-core machine, so 400 K+ steps fit in under 3 hours.

    python benchmarks/train_speed.py [--quick] [--preset lightstage-paper] [--threads N]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _common import finish, print_table

from lumimvs.model import FeatureNet, NetworkConfig
from lumimvs.render.sampling import sample_training_batch
from lumimvs.rig import get_preset
from lumimvs.train.config import PHASE_SHARES, TrainConfig
from lumimvs.train.loop import make_optimizer, phase_loss, phase_params


def time_phase(rig, phase: str, steps: int, warmup: int, k: int = 25) -> dict:
    cfg = TrainConfig(rig=rig.name, k=k)
    torch.manual_seed(0)
    net = FeatureNet(NetworkConfig(n_leds=rig.n_leds)).train()
    opt = make_optimizer(phase_params(net, phase), cfg.lr)
    rng = np.random.default_rng(0)
    buf = np.empty((2 * k, 1, rig.n_leds), np.float32)
    t = {"render": 0.0, "forward": 0.0, "backward": 0.0, "optimizer": 0.0}
    wall0 = None
    for i in range(warmup + steps):
        if i == warmup:
            t = dict.fromkeys(t, 0.0)
            wall0 = time.perf_counter()
        t0 = time.perf_counter()
        batch = sample_training_batch(rig, k, rng, out=buf)
        x, v = torch.from_numpy(batch.lumitexels), torch.from_numpy(batch.view_spec)
        t1 = time.perf_counter()
        loss, _ = phase_loss(net, phase, x, v, cfg)
        t2 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t3 = time.perf_counter()
        opt.step()
        loss.item()
        t4 = time.perf_counter()
        for key, dt in zip(t, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            t[key] += dt
    wall = time.perf_counter() - wall0
    return {"phase": phase, "steps_per_s": steps / wall, "ms_per_step": 1e3 * wall / steps,
            **{f"{key}_ms": 1e3 * v / steps for key, v in t.items()}, "render_share": t["render"] / wall}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer steps (about 15 s)")
    ap.add_argument("--preset", default="lightstage-paper")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: PyTorch's)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    rig = get_preset(args.preset)
    steps, warmup = (60, 10) if args.quick else (300, 30)
    sample_training_batch(rig, 2, np.random.default_rng(0))  # JIT compile outside the timing
    res = {ph: time_phase(rig, ph, steps, warmup) for ph in ("sensitive", "insensitive", "joint")}

    # the paper's schedule: time per step weighted 1 : 1 : 3
    sec = sum(PHASE_SHARES[ph] / res[ph]["steps_per_s"] for ph in res)
    render = sum(PHASE_SHARES[ph] * res[ph]["render_ms"] / 1e3 for ph in res)
    sched_steps_per_s, sched_render_share = 1.0 / sec, render / sec
    rows = [{"phase": ph, "steps/s": f"{r['steps_per_s']:.1f}", "ms/step": f"{r['ms_per_step']:.1f}",
             "render ms": f"{r['render_ms']:.1f}", "forward ms": f"{r['forward_ms']:.1f}",
             "backward ms": f"{r['backward_ms']:.1f}", "Adam ms": f"{r['optimizer_ms']:.1f}",
             "render share": f"{r['render_share']:.0%}"} for ph, r in res.items()]
    rows.append({"phase": "schedule 1:1:3", "steps/s": f"{sched_steps_per_s:.1f}",
                 "ms/step": f"{1e3 / sched_steps_per_s:.1f}", "render share": f"{sched_render_share:.0%}"})
    print(f"{rig.name}: {rig.n_leds} LEDs, k = 25, torch threads {torch.get_num_threads()}, {steps} timed steps per phase")
    print_table(rows, ["phase", "steps/s", "ms/step", "render ms", "forward ms", "backward ms", "Adam ms", "render share"])
    print(f"the paper's 500K steps: {500_000 / sched_steps_per_s / 3600:.1f} h")
    finish("train_speed", {
        "leds": rig.n_leds, "k": 25, "steps_per_s": sched_steps_per_s, "render_share": sched_render_share,
        "joint_steps_per_s": res["joint"]["steps_per_s"], "phases": res, "quick": args.quick,
    })


if __name__ == "__main__":
    main()
