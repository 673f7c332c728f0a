"""Held-out evaluation of a feature network: ``L_main`` on a fixed, seeded set of batches.

The quantity of the paper's Table 1: the E1 loss without the regulariser, for ``k = 25`` point
pairs per batch, averaged over many batches. Features that carry no information give about
``k ln k = 80.47``; the paper's two-branch network 10.33.

The held-out set is drawn from its own seed stream (``EVAL_SEED`` with the tag ``_EVAL_STREAM``),
which no training run uses (``TrainConfig`` draws from ``[seed, TRAIN_STREAM]`` and its ranks' streams), so the set is
the same for every model of a rig and never seen in training. The network runs in evaluation mode
(no measurement noise). The standard error over batches is reported with the mean; with 200
batches it is 0.1-0.3 (measured: a random-init network 0.09 / 0.11 on the paper / lite rig,
per-batch std 1.2-1.5; a network trained 400 steps on ``lightstage-lite``, L_main 42.7, 0.26 with a
per-batch std of 3.6), inside the +-0.5 the comparison with the paper needs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from lumimvs.model.loss import consistency_loss, e1_loss
from lumimvs.model.network import FeatureNet, RigMismatchError
from lumimvs.model.sensor_noise import SensorNoiseConfig, noisy_measurements
from lumimvs.render.sampling import SamplingConfig, sample_training_batch

#: Seed of the held-out set (the same for every model, so numbers are comparable).
EVAL_SEED = 20211011
#: Second word of the held-out seed sequence; training uses another (``lumimvs.train.tasks.lightstage.TRAIN_STREAM``).
_EVAL_STREAM = 0xE7A1
DEFAULT_BATCHES = 200


def heldout_rng(seed: int = EVAL_SEED) -> np.random.Generator:
    """The generator of the held-out set (independent of every training stream)."""
    return np.random.default_rng([int(seed), _EVAL_STREAM])


@torch.no_grad()
def evaluate_model(net: FeatureNet, rig, n_batches: int = DEFAULT_BATCHES, k: int = 25, seed: int = EVAL_SEED,
                   branch: str | None = None, device: str | torch.device | None = None,
                   sampling: SamplingConfig | None = None,
                   sensor_noise: SensorNoiseConfig | None = None) -> dict[str, Any]:
    """Held-out ``L_main`` of ``net`` on ``rig``.

    Args:
        net: a pattern-mode ``FeatureNet`` for ``rig`` (``config.n_leds == rig.n_leds``).
        rig: the ``lumimvs.rig.Rig`` whose renderer makes the held-out lumitexels.
        n_batches: number of ``k``-pair batches averaged (200: standard error 0.1-0.3).
        k: pairs per batch (25 = the paper's, what Table 1 is comparable with).
        seed: seed of the held-out set; keep the default to compare models.
        branch: which output to score (default the model's own; ``"sensitive"`` /
            ``"insensitive"`` scores one branch's code of a two-branch model).
        device: where to run the network (default: where its parameters are).
        sampling: distribution of the held-out points (default ``SamplingConfig()``: the training distribution).
        sensor_noise: score the features of measurements rebuilt from noisy pos/neg photos
            (``lumimvs.model.sensor_noise``), drawn from a generator seeded by ``seed``, so the
            noise too is the same for every model; default ``None``, noise-free (the paper's measure).

    Returns:
        ``{"l_main": mean, "stderr": std / sqrt(batches), "std": per-batch std, "k", "batches",
        "seed", "branch", "rig_name", "rig_fingerprint"}``; with clusters (``sampling.cluster_size``
        dividing ``k``) also ``consistency`` and ``consistency_stderr``: ``consistency_loss`` of the
        clusters, what the training's consistency term scores. The network's train/eval mode is
        restored afterwards.

    Raises:
        RigMismatchError: the network expects another LED count (or is a raw-input model).
        ValueError: ``n_batches < 2`` or ``k < 2``.
    """
    if n_batches < 2 or k < 2:
        raise ValueError(f"need n_batches >= 2 and k >= 2, got {n_batches}, {k}")
    cfg = net.config
    if cfg.raw_mode:
        raise RigMismatchError("a raw-input model (no pattern layer) cannot be evaluated on rendered lumitexels")
    if cfg.n_leds != rig.n_leds:
        raise RigMismatchError(f"the model expects {cfg.n_leds} LEDs, rig {rig.name!r} has {rig.n_leds}")
    branch = branch or cfg.branch
    if device is None:
        device = next(net.parameters()).device
    rng = heldout_rng(seed)
    sampling = sampling if sampling is not None else SamplingConfig()
    buf = np.empty((2 * k, 1, rig.n_leds), np.float32)
    was_training = net.training
    net.eval()
    losses = np.empty(n_batches)
    c = sampling.cluster_size
    clustered = c > 1 and k % c == 0
    cons = np.empty(n_batches)
    noise_gen = None
    if sensor_noise is not None:
        noise_gen = torch.Generator(device="cpu")
        noise_gen.manual_seed(int(np.random.SeedSequence([int(seed), _EVAL_STREAM, 1]).generate_state(1)[0]))
    try:
        for b in range(n_batches):
            batch = sample_training_batch(rig, k, rng, sampling, out=buf)
            x = torch.from_numpy(batch.lumitexels).to(device)
            v = torch.from_numpy(batch.view_spec).to(device)
            if sensor_noise is None:
                h = net(x, v, branch)  # (k, 2, d)
            else:
                h = net.features_from_measurements(*_noisy_measure(net, x, branch, sensor_noise, noise_gen), v, branch)
            losses[b] = float(e1_loss(h[:, 0], h[:, 1]))
            if clustered:
                hc = h.reshape(k // c, c, 2, h.shape[-1])
                cons[b] = float(consistency_loss(hc[:, :, 0], hc[:, :, 1]))
    finally:
        net.train(was_training)
    std = float(losses.std(ddof=1))
    extra = {} if sensor_noise is None else {"sensor_noise": sensor_noise.to_dict()}
    if clustered:
        extra.update(consistency=float(cons.mean()), consistency_stderr=float(cons.std(ddof=1) / math.sqrt(n_batches)))
    return {**extra,
        "l_main": float(losses.mean()), "stderr": std / math.sqrt(n_batches), "std": std, "k": int(k),
        "batches": int(n_batches), "seed": int(seed), "branch": branch, "rig_name": rig.name,
        "rig_fingerprint": rig.fingerprint(),
    }


def _noisy_measure(net: FeatureNet, x: torch.Tensor, branch: str, cfg: SensorNoiseConfig, gen: torch.Generator):
    """``(meas_sens, meas_insens)`` of ``x`` rebuilt from noisy photos; ``None`` for a branch not scored."""
    out = []
    for layer, name in ((net.sensitive_patterns, "sensitive"), (net.insensitive_patterns, "insensitive")):
        wanted = layer is not None and branch in ("both", name)
        out.append(noisy_measurements(x, layer.normalized_weight(), cfg, gen) if wanted else None)
    return tuple(out)
