"""The lightstage task: lumitexel pairs of a rig rendered on the fly (paper, "Training").

Each step draws ``k`` random surface points seen at two turntable angles
(``lumimvs.render.sampling.sample_training_batch``, with the domain-randomisation options of
``TrainConfig``) from the rank's numpy generator; the network multiplies every measurement by
``N(1, noise_sigma)`` (or rebuilds it from noisy photos, ``sensor_noise``) from its torch generator.
The held-out loss is ``lumimvs.train.evaluate.evaluate_model`` on the paper's generator. A run is
tied to its rig by the rig's fingerprint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lumimvs.model.network import FeatureNet, NetworkConfig
from lumimvs.render.sampling import SamplingConfig, sample_training_batch
from lumimvs.train.config import LATER_FIELDS, RUNTIME_FIELDS, TrainConfig
from lumimvs.train.evaluate import EVAL_SEED, evaluate_model
from lumimvs.train.task import Draw, Task

CONFIG_FORMAT = "lumimvs.train-config"
TRAIN_STREAM = 0x7A1  # second word of the training seed sequence (the held-out set uses another)


def resolve_rig(spec):
    """The ``Rig`` of a preset name or a ``rig.json`` path."""
    from lumimvs.rig import load_rig

    return load_rig(str(spec))


#: The ``TrainConfig`` fields that are ``SamplingConfig`` fields of the same meaning (its
#: ``noise_sigma`` is not: the training noise goes to the network). ``lumimvs.adapt`` reads a
#: model's generator distribution from its card by the same list.
SAMPLING_FIELDS = ("occlusion", "metal_share", "max_pair_angle", "cluster_size", "cluster_radius", "led_gain_sigma",
                   "led_position_sigma", "led_size", "led_size_samples", "view_gain_sigma", "interreflection",
                   "interreflection_strength", "conductor_share", "conductor_fresnel", "exact_dielectric_share",
                   "coat_share", "coat_brushed_metals", "correlated_masking_share")


def sampling_config(cfg: TrainConfig) -> SamplingConfig:
    """The training distribution a ``TrainConfig`` asks for."""
    return SamplingConfig(**{f: getattr(cfg, f) for f in SAMPLING_FIELDS})


def consistency_sampling(cfg: TrainConfig) -> SamplingConfig | None:
    """The distribution of the consistency term's clusters (``TrainConfig.consistency_weight``): the
    training distribution's physics, as clusters of neighbours seen from views within the stereo's
    reach; ``None`` without the term. The joint phase only uses them, but they are drawn in every
    phase, so that a run's random stream does not depend on where a phase starts."""
    if cfg.consistency_weight <= 0:
        return None
    return SamplingConfig(**{**{f: getattr(cfg, f) for f in SAMPLING_FIELDS},
                             "cluster_size": cfg.consistency_cluster_size, "cluster_radius": cfg.consistency_radius,
                             "max_pair_angle": cfg.consistency_max_pair_angle})


class LightstageTask(Task):
    """Train ``FeatureNet`` for a rig (``TrainConfig.rig``) on rendered lumitexels."""

    config_format = CONFIG_FORMAT
    stream = TRAIN_STREAM
    fingerprint_key = "rig_fingerprint"
    runtime_fields = RUNTIME_FIELDS
    later_fields = LATER_FIELDS
    desc = "train"

    def __init__(self, config: TrainConfig, rig=None):
        self.rig = rig if rig is not None else resolve_rig(config.rig)
        self.config = config.resolved(self.rig)

    def network_config(self) -> NetworkConfig:
        return self.config.network

    def phase_steps(self) -> dict[str, int]:
        return self.config.phase_steps()

    def doc_extras(self) -> dict[str, Any]:
        return {"rig_name": self.rig.name, "rig_fingerprint": self.rig.fingerprint()}

    def fingerprint_mismatch(self, path: Path, saved: dict[str, Any]) -> str:
        return (f"{path}: the run was trained on rig {saved.get('rig_name')!r} (fingerprint "
                f"{saved.get('rig_fingerprint')}), not on {self.rig.name!r} (fingerprint "
                f"{self.rig.fingerprint()}); was its rig.json changed?")

    def sampler(self, rng: np.random.Generator) -> Draw:
        rig, k, sampling = self.rig, self.config.k, sampling_config(self.config)
        buf = np.empty((2 * k, 1, rig.n_leds), np.float32)  # reused: the renderer writes in place
        clusters = consistency_sampling(self.config)
        n_c = self.config.consistency_clusters * self.config.consistency_cluster_size
        buf_c = np.empty((2 * n_c, 1, rig.n_leds), np.float32) if clusters is not None else None

        def draw():
            batch = sample_training_batch(rig, k, rng, sampling, out=buf)
            if clusters is None:
                return batch.lumitexels, batch.view_spec
            more = sample_training_batch(rig, n_c, rng, clusters, out=buf_c)  # after the main batch: its draws are as before
            return (np.concatenate([batch.lumitexels, more.lumitexels]),
                    np.concatenate([batch.view_spec, more.view_spec]))

        return draw

    def heldout(self, net: FeatureNet, device) -> dict[str, Any]:
        cfg = self.config
        ev = evaluate_model(net, self.rig, n_batches=cfg.eval_batches, k=cfg.k, seed=EVAL_SEED, device=device)
        return {key: ev[key] for key in ("l_main", "stderr", "k", "batches", "seed")}

    def card_extras(self, doc: dict[str, Any]) -> dict[str, Any]:
        return {"rig_fingerprint": self.rig.fingerprint(), "rig_name": self.rig.name, "rig_spec": self.config.rig}
