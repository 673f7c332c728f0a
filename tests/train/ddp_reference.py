"""The weights of an in-process simulation of data-parallel ranks, for ``test_ddp.py``.

    python tests/train/ddp_reference.py OUT.pt STEPS RANK [RANK ...]

One process averages the losses of the ranks' batches (each from its own seeded stream and noise
generator) before each backward pass. It runs in a fresh process because a numba kernel
compiled in a process rounds its last bit differently from the same kernel loaded from numba's
cache (docs/results.md, "Byte-identical outputs"), and Adam turns such differences in near-zero
gradients into whole steps: the simulation must read the kernels the ranks read.
"""

from __future__ import annotations

import sys

import torch

from lumimvs.train.config import TrainConfig
from lumimvs.train.engine import initial_state
from lumimvs.train.loop import make_optimizer, phase_loss, phase_params
from lumimvs.train.tasks.lightstage import LightstageTask


def simulated_ranks(steps: int, ranks: tuple[int, ...]) -> dict[str, torch.Tensor]:
    task = LightstageTask(TrainConfig(rig="lightstage-lite", lr=2e-3, steps_sensitive=0, steps_insensitive=0,
                                      steps_joint=steps, device="cpu"))
    states = [initial_state(task, None, None, r) for r in ranks]
    net = states[0][0].train()
    draws = [(task.sampler(rng), gen) for _, rng, gen, *_ in states]
    opt = make_optimizer(phase_params(net, "joint"), task.config.lr)
    for _ in range(steps):
        losses = []
        for draw, gen in draws:
            net.set_generator(gen)
            x, v = draw()
            losses.append(phase_loss(net, "joint", torch.from_numpy(x), torch.from_numpy(v), task.config)[0])
        opt.zero_grad(set_to_none=True)
        (sum(losses) / len(losses)).backward()
        opt.step()
    return net.state_dict()


if __name__ == "__main__":
    torch.set_num_threads(1)  # the ranks' thread count: the same float reductions
    out, steps, *ranks = sys.argv[1:]
    torch.save(simulated_ranks(int(steps), tuple(int(r) for r in ranks)), out)
