"""Training of ``FeatureNet`` on lumitexel pairs rendered on the fly (paper, "Training").

Schedule (paper, "Experiments"; DESIGN.md "Network and training"): three phases run one after the
other, counted by one global step:

1. ``sensitive``: the intensity-sensitive branch alone (its pattern layer and MLP), loss
   ``L_main`` on its unit code;
2. ``insensitive``: the intensity-insensitive branch alone, ``L_main`` on its unit code;
3. ``joint``: the whole network (both branches and the combine layer), loss
   ``L_main + lam * ||W_combine||``.

Each phase starts a **fresh Adam** (lr ``TrainConfig.lr``): the phases optimise different parameter
sets and different losses (the joint phase adds the combine layer and the regulariser), so moment
estimates of a previous phase describe another problem; the paper pre-trains the branches and then
trains the complete network as separate trainings. A single-branch model (``network.branch`` =
``"sensitive"`` / ``"insensitive"``) has no pre-training: all its steps are ``joint`` steps.

Each step draws ``k`` random surface points seen at two turntable angles
(``lumimvs.render.sampling.sample_training_batch``) from one ``numpy.random.Generator`` and
multiplies every measurement by ``N(1, noise_sigma)`` from one ``torch.Generator``; both states
are in the checkpoint, so ``run(..., resume=True)`` continues exactly: a run stopped at step ``s``
and resumed ends with bit-identical weights to an uninterrupted one (tested on the CPU). That needs
the same device, the same torch thread count (the matmul reductions depend on it) and the same
PyTorch build; ``device`` and ``threads`` may be changed on resume, but then the continuation is
only statistically equivalent. CUDA kernels are not all deterministic.

The run folder::

    RUN/config.json           resolved configuration (+ rig name and fingerprint)
    RUN/log.jsonl             one record every log_every steps: step, phase, loss, l_main, steps_per_s, ...
    RUN/checkpoints/last.pt   full state, written atomically every checkpoint_every steps, at the end,
                              and on Ctrl-C
    RUN/model/                the final model (lumimvs.model.save_model) with its card, including the
                              held-out L_main of lumimvs.train.evaluate
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import io
import json
import math
import shutil
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.files import (
    OutputExistsError,
    atomic_path,
    write_json_atomic,
    write_text_atomic,
)
from lumimvs.model.loss import e1_loss, total_loss
from lumimvs.model.network import (
    FeatureNet,
    NetworkConfig,
    load_model,
    resolve_model_dir,
    save_model,
)
from lumimvs.model.sensor_noise import SensorNoiseConfig
from lumimvs.render.sampling import SamplingConfig, sample_training_batch
from lumimvs.train.evaluate import DEFAULT_BATCHES, EVAL_SEED, evaluate_model

PHASES = ("sensitive", "insensitive", "joint")
CONFIG_FILE = "config.json"
LOG_FILE = "log.jsonl"
CHECKPOINT_FILE = "checkpoints/last.pt"
MODEL_DIR = "model"
CONFIG_FORMAT = "lumimvs.train-config"
CHECKPOINT_FORMAT = "lumimvs.checkpoint"
CHECKPOINT_VERSION = 1
# A checkpoint file is this magic line, the sha256 (hex) of the payload and a newline, then the
# torch.save payload: truncation and corruption are caught before unpickling.
_CKPT_MAGIC = b"LUMIMVS-CKPT-1\n"
_TRAIN_STREAM = 0x7A1  # second word of the training seed sequence (evaluate uses another)
#: Fields that may differ when resuming: they do not change the result.
RUNTIME_FIELDS = ("device", "threads", "checkpoint_every", "log_every")
#: Share of a total step budget (``--steps N``) given to each phase of a two-branch model: the paper's 100K:100K:300K.
PHASE_SHARES = {"sensitive": 0.2, "insensitive": 0.2, "joint": 0.6}


class CheckpointError(FormatError):
    """A checkpoint file is missing, truncated, corrupted or of another format."""


class ConfigMismatchError(LumimvsError):
    """``--resume`` with a configuration other than the run's."""


@dataclass
class TrainConfig:
    """Everything that determines a training run (saved as ``RUN/config.json``)."""

    rig: str = "lightstage-paper"
    """Rig: a preset name (``lightstage-paper``, ``lightstage-lite``) or the path of a ``rig.json``."""

    steps_sensitive: int = 100_000
    """Steps of phase 1, the intensity-sensitive branch alone (the paper: 100K). Forced to 0 when that
    branch is absent or the model has a single branch."""

    steps_insensitive: int = 100_000
    """Steps of phase 2, the intensity-insensitive branch alone (the paper: 100K). Forced to 0 like
    ``steps_sensitive``."""

    steps_joint: int = 300_000
    """Steps of phase 3, the whole network with the combine layer and regulariser (the paper: 300K).
    The paper's 500K steps in all take about 4-5 hours on 2 CPU cores at 30-35 steps/s."""

    k: int = 25
    """Point pairs per batch (the paper: 25; L_main of uninformative features is about k ln k)."""

    lr: float = 1e-4
    """Adam learning rate (the paper: 1e-4); each phase starts a fresh Adam."""

    lam: float = 3.0
    """Weight of the regulariser ``||W_combine||`` in the joint phase (the paper: 3)."""

    reg_kind: str = "fro"
    """Reading of the regulariser (``lumimvs.model.loss.regularizer``): ``fro``, ``l1`` or ``rows``."""

    noise_sigma: float = 0.01
    """Std of the multiplicative ``N(1, sigma)`` measurement noise in training (the paper: 1 %).
    Copied into the network configuration's ``noise_sigma``."""

    sensor_noise: SensorNoiseConfig | dict | None = None
    """Physical photo noise instead of the multiplicative ``noise_sigma`` (``None``: the paper's 1 %):
    a ``lumimvs.model.sensor_noise.SensorNoiseConfig`` or a dict of its fields; the measurements are
    rebuilt from noisy positive and negative photos. Copied into the network configuration."""

    occlusion: float = 0.0
    """Share of the training points self-shadowed by a random occluder fixed in the object frame
    (``lumimvs.render.sampling.SamplingConfig.occlusion``; 0 = the paper's unoccluded generator)."""

    metal_share: float = 0.0
    """Share of the training points whose material is redrawn from a brushed-metal prior (dark,
    shiny, strongly anisotropic; ``lumimvs.render.sampling.SamplingConfig.metal_share``; 0 = the
    paper's generator)."""

    max_pair_angle: float | None = None
    """Largest turntable angle (degrees) between the two views of a training pair
    (``lumimvs.render.sampling.SamplingConfig.max_pair_angle``; ``None`` = any, the paper's generator)."""

    cluster_size: int = 1
    """Training points per cluster of neighbours a few mm apart, same material, same views
    (``lumimvs.render.sampling.SamplingConfig.cluster_size``; 1 = independent points, the paper's generator)."""

    cluster_radius: float = 3.0
    """Largest distance (mm) of a cluster's neighbours from its anchor."""

    led_gain_sigma: float = 0.0
    """LED calibration error: per-LED factors ``N(1, sigma)`` shared by a batch
    (``lumimvs.render.sampling.SamplingConfig.led_gain_sigma``; 0 = the paper's generator)."""

    view_gain_sigma: float = 0.0
    """Camera gain error per view (``SamplingConfig.view_gain_sigma``; 0 = the paper's generator)."""

    interreflection: float = 0.0
    """Share of the points given a smooth interreflection term (``SamplingConfig.interreflection``; 0 = none)."""

    interreflection_strength: float = 0.3
    """Largest strength of that term, relative to the lumitexel's mean (``SamplingConfig.interreflection_strength``)."""

    init: str | None = None
    """A model folder (or ``default``) whose weights start the run instead of a random
    initialisation: fine-tuning. Its network configuration must equal this run's."""

    freeze_patterns: bool = False
    """Keep the pattern layers (the lighting patterns a capture photographs) fixed and train only the
    networks after them, so that captures already photographed with the initial model's patterns
    (``init``) stay valid for the fine-tuned model."""

    seed: int = 0
    """Seed of the network initialisation, the training samples and the noise."""

    network: NetworkConfig | dict | None = None
    """Network shape: a ``NetworkConfig``, or a dict of its fields overriding the defaults, or ``None``
    (defaults: 3 sensitive + 5 insensitive measurements, 8 + 8 code entries). ``n_leds`` is taken from
    the rig; a pattern-mode network is required."""

    checkpoint_every: int = 1000
    """Write ``checkpoints/last.pt`` every this many steps (and always at the end and on Ctrl-C)."""

    log_every: int = 100
    """Append a record to ``log.jsonl`` every this many steps (mean loss of the steps since the last record)."""

    eval_batches: int = DEFAULT_BATCHES
    """Batches of the held-out evaluation of the final model (its card's ``heldout_loss``)."""

    device: str = "auto"
    """``auto`` (CUDA if available, else CPU), ``cpu`` or ``cuda`` (or ``cuda:N``). Rendering is on the CPU.
    May differ on resume (see the module docstring for what that does to exactness)."""

    threads: int | None = None
    """``torch.set_num_threads`` for the run; ``None`` keeps PyTorch's default. Keep it for an exact resume."""

    def __post_init__(self):
        if isinstance(self.network, dict):
            self.network = dict(self.network)
        if self.sensor_noise is not None and not isinstance(self.sensor_noise, SensorNoiseConfig):
            try:
                self.sensor_noise = SensorNoiseConfig.from_dict(self.sensor_noise)
            except FormatError as e:
                raise FormatError("<train config>", f"sensor_noise.{e.field}" if e.field else "sensor_noise",
                                  e.problem) from None

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        if isinstance(self.network, NetworkConfig):
            d["network"] = self.network.to_dict()
        if isinstance(self.sensor_noise, SensorNoiseConfig):
            d["sensor_noise"] = self.sensor_noise.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "<train config>") -> TrainConfig:
        if not isinstance(d, dict):
            raise FormatError(source, None, "expected an object")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise FormatError(source, unknown[0], f"unknown field (known: {sorted(known)})")
        cfg = cls(**d)
        if isinstance(cfg.network, dict) and "n_leds" in cfg.network:
            try:
                cfg.network = NetworkConfig.from_dict(cfg.network)
            except FormatError as e:
                raise FormatError(source, f"network.{e.field}" if e.field else "network", e.problem) from None
        return cfg

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Raise ``FormatError`` naming the offending field."""
        def bad(fld, problem):
            raise FormatError("<train config>", fld, problem)

        def int_field(fld, lo):
            v = getattr(self, fld)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                bad(fld, f"must be an integer >= {lo}, got {v!r}")

        if not isinstance(self.rig, (str, Path)) or not str(self.rig):
            bad("rig", f"must be a preset name or a rig.json path, got {self.rig!r}")
        for fld in ("steps_sensitive", "steps_insensitive", "steps_joint", "seed"):
            int_field(fld, 0)
        for fld in ("k", "eval_batches"):
            int_field(fld, 2)
        for fld in ("checkpoint_every", "log_every"):
            int_field(fld, 1)
        for fld, positive in (("lr", True), ("lam", False)):
            v = getattr(self, fld)
            if (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                    or (v <= 0 if positive else v < 0)):
                bad(fld, f"must be a finite number {'> 0' if positive else '>= 0'}, got {v!r}")
        if self.reg_kind not in ("fro", "l1", "rows"):
            bad("reg_kind", f"must be 'fro', 'l1' or 'rows', got {self.reg_kind!r}")
        if not (isinstance(self.noise_sigma, (int, float)) and 0 <= self.noise_sigma < 1):
            bad("noise_sigma", f"must be in [0, 1), got {self.noise_sigma!r}")
        if isinstance(self.occlusion, bool) or not (isinstance(self.occlusion, (int, float)) and 0 <= self.occlusion <= 1):
            bad("occlusion", f"must be in [0, 1], got {self.occlusion!r}")
        if isinstance(self.metal_share, bool) or not (isinstance(self.metal_share, (int, float)) and 0 <= self.metal_share <= 1):
            bad("metal_share", f"must be in [0, 1], got {self.metal_share!r}")
        if self.max_pair_angle is not None and (isinstance(self.max_pair_angle, bool) or not (
                isinstance(self.max_pair_angle, (int, float)) and 0 < self.max_pair_angle <= 180)):
            bad("max_pair_angle", f"must be in (0, 180] degrees or null, got {self.max_pair_angle!r}")
        if isinstance(self.cluster_size, bool) or not isinstance(self.cluster_size, int) or not 1 <= self.cluster_size <= self.k:
            bad("cluster_size", f"must be an integer in [1, k = {self.k}], got {self.cluster_size!r}")
        if isinstance(self.cluster_radius, bool) or not (isinstance(self.cluster_radius, (int, float))
                                                         and 0 < self.cluster_radius < math.inf):
            bad("cluster_radius", f"must be a finite number > 0 (mm), got {self.cluster_radius!r}")
        for fld, hi in (("led_gain_sigma", math.inf), ("view_gain_sigma", math.inf), ("interreflection", 1.0),
                        ("interreflection_strength", math.inf)):
            v = getattr(self, fld)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and 0 <= v <= hi and math.isfinite(v)):
                bad(fld, f"must be a finite number in [0, {hi:g}], got {v!r}")
        if not isinstance(self.freeze_patterns, bool):
            bad("freeze_patterns", f"must be true or false, got {self.freeze_patterns!r}")
        if self.init is not None and (not isinstance(self.init, str) or not self.init):
            bad("init", f"must be a model folder, 'default' or null, got {self.init!r}")
        if not isinstance(self.device, str) or not (self.device in ("auto", "cpu") or self.device.startswith("cuda")):
            bad("device", f"must be 'auto', 'cpu' or 'cuda[:N]', got {self.device!r}")
        if self.threads is not None:
            int_field("threads", 1)
        if self.network is not None and not isinstance(self.network, (dict, NetworkConfig)):
            bad("network", "must be a NetworkConfig, a dict of its fields, or null")

    def resolved(self, rig) -> TrainConfig:
        """A copy with the network configuration complete for ``rig`` and absent phases set to 0."""
        self.validate()
        if isinstance(self.network, NetworkConfig):
            net = self.network.to_dict()
        else:
            net = dict(self.network or {})
        if net.get("raw_inputs") is not None:
            raise FormatError("<train config>", "network.raw_inputs", "the trainer needs a pattern-mode network "
                              "(raw-input models are trained on measured data, not on rendered lumitexels)")
        if net.get("n_leds") not in (None, rig.n_leds):
            raise FormatError("<train config>", "network.n_leds",
                              f"is {net['n_leds']} but rig {rig.name!r} has {rig.n_leds} LEDs")
        net["n_leds"] = rig.n_leds
        net["noise_sigma"] = float(self.noise_sigma)
        if self.sensor_noise is not None:
            net["sensor_noise"] = self.sensor_noise.to_dict()
        else:
            net.pop("sensor_noise", None)
        branch = net.get("branch", "both")
        if branch == "sensitive":
            net.setdefault("m_insensitive", 0)
        elif branch == "insensitive":
            net.setdefault("m_sensitive", 0)
        try:
            netcfg = NetworkConfig.from_dict(net)
        except FormatError as e:
            raise FormatError("<train config>", f"network.{e.field}" if e.field else "network", e.problem) from None
        except TypeError as e:
            raise FormatError("<train config>", "network", str(e)) from None
        out = dataclasses.replace(self, network=netcfg, rig=str(self.rig))
        if netcfg.branch != "both":
            out.steps_sensitive = out.steps_insensitive = 0
        return out

    def phase_steps(self) -> dict[str, int]:
        return {"sensitive": self.steps_sensitive, "insensitive": self.steps_insensitive, "joint": self.steps_joint}

    @property
    def total_steps(self) -> int:
        return self.steps_sensitive + self.steps_insensitive + self.steps_joint


def split_steps(total: int, branch: str = "both") -> dict[str, int]:
    """A total step budget -> steps per phase: 1 : 1 : 3 like the paper (100K + 100K + 300K) for a
    two-branch model, everything in the joint phase for a single-branch model."""
    if branch != "both":
        return {"steps_sensitive": 0, "steps_insensitive": 0, "steps_joint": int(total)}
    s = round(total * PHASE_SHARES["sensitive"])
    i = round(total * PHASE_SHARES["insensitive"])
    return {"steps_sensitive": s, "steps_insensitive": i, "steps_joint": int(total) - s - i}


def resolve_rig(spec):
    from lumimvs.rig import load_rig

    return load_rig(str(spec))


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise LumimvsError(f"device {name!r} requested but CUDA is not available (use --device cpu)")
    return torch.device(name)


# --------------------------------------------------------------------------- checkpoints
def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` atomically as magic + sha256 + ``torch.save`` payload."""
    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    digest = hashlib.sha256(payload).hexdigest().encode()
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(_CKPT_MAGIC + digest + b"\n")
        f.write(payload)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint written by ``save_checkpoint``; ``CheckpointError`` naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, None, "no such file")
    data = path.read_bytes()
    head = len(_CKPT_MAGIC) + 65
    if len(data) < head or not data.startswith(_CKPT_MAGIC):
        raise CheckpointError(path, None, "not a lumimvs checkpoint (bad header; truncated or another file?)")
    digest, payload = data[len(_CKPT_MAGIC):head - 1], data[head:]
    if hashlib.sha256(payload).hexdigest().encode() != digest:
        raise CheckpointError(path, None, "checksum mismatch: the file is truncated or corrupted")
    try:
        state = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many types for bad payloads
        raise CheckpointError(path, None, f"cannot be read ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(path, "format", f"expected {CHECKPOINT_FORMAT!r}")
    if state.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(path, "version", f"unsupported version {state.get('version')!r}")
    for key in ("config", "step", "phase", "model", "numpy_rng", "noise_rng"):
        if key not in state:
            raise CheckpointError(path, key, "missing")
    return state


# --------------------------------------------------------------------------- the run
def _phase_params(net: FeatureNet, phase: str, freeze_patterns: bool = False) -> list[torch.nn.Parameter]:
    """The parameters a phase optimises; with ``freeze_patterns`` never the pattern layers'."""
    if phase == "joint":
        params = list(net.parameters())
    else:
        mods = ((net.sensitive_patterns, net.sensitive_mlp) if phase == "sensitive"
                else (net.insensitive_patterns, net.insensitive_pre, net.insensitive_post))
        params = [p for m in mods if m is not None for p in m.parameters()]
    if freeze_patterns:
        frozen = {id(p) for layer in (net.sensitive_patterns, net.insensitive_patterns) if layer is not None
                  for p in layer.parameters()}
        params = [p for p in params if id(p) not in frozen]
    return params


def _make_optimizer(params: list[torch.nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam, fused where this PyTorch has it for the parameters' device (CPU fused Adam: about 3x
    faster than the per-tensor loop over the 3.2 M parameters of the default network)."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


def _phase_loss(net: FeatureNet, phase: str, x: torch.Tensor, v: torch.Tensor, cfg: TrainConfig):
    """(total loss, L_main) of one batch ``x (k, 2, L)``, ``v (k, 2, V)``."""
    if phase == "joint":
        h = net(x, v)
        main = e1_loss(h[:, 0], h[:, 1])
        if net.combine_weight is None or cfg.lam == 0:
            return main, main
        total = total_loss(h[:, 0], h[:, 1], net.combine_weight, cfg.lam, cfg.reg_kind)
        return total, main
    h = net(x, v, branch=phase)
    main = e1_loss(h[:, 0], h[:, 1])
    return main, main


#: Fields added after runs were first saved: an older run's config without them had their default.
_LATER_FIELDS = {"occlusion": 0.0, "init": None, "metal_share": 0.0, "max_pair_angle": None, "cluster_size": 1,
                 "cluster_radius": 3.0, "sensor_noise": None, "led_gain_sigma": 0.0, "view_gain_sigma": 0.0,
                 "interreflection": 0.0, "interreflection_strength": 0.3,
                 "freeze_patterns": False}


def _comparable(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in {**_LATER_FIELDS, **d}.items() if k not in RUNTIME_FIELDS}


def _read_run_config(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(path, None, f"cannot be read as JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != CONFIG_FORMAT or not isinstance(doc.get("config"), dict):
        raise FormatError(path, "format", f"expected a {CONFIG_FORMAT!r} document with a 'config' object")
    return doc


def read_run_config(run_dir: str | Path) -> TrainConfig:
    """The ``TrainConfig`` saved in a run folder's ``config.json``."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise FormatError(path, None, "no such file (not a training run folder?)")
    return TrainConfig.from_dict(_read_run_config(path)["config"], str(path))


def _check_same_config(path: Path, saved: dict[str, Any], now: dict[str, Any], what: str) -> None:
    a, b = _comparable(saved), _comparable(now)
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if diff:
        details = "; ".join(f"{k}: {a.get(k)!r} in the run, {b.get(k)!r} now" for k in diff[:4])
        raise ConfigMismatchError(f"{path}: cannot resume with a different {what} ({details}); "
                                  "start a new run (another --out) or pass the run's settings")


class _CleanStop(KeyboardInterrupt):
    """Ctrl-C taken at a step boundary: the state is consistent and is checkpointed."""


class _DeferredInterrupt:
    """Turn SIGINT into a flag checked between steps, so Ctrl-C stops at a clean step boundary."""

    def __init__(self):
        self.hit = False
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        if self.hit:  # a second Ctrl-C: stop at once, without a checkpoint (the step may be half done)
            raise KeyboardInterrupt
        self.hit = True

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


def run_paths(out_dir: Path, resume: bool, overwrite: bool) -> tuple[Path, Path, Path, Path]:
    """``(config, log, checkpoint, model)`` paths of the run folder ``out_dir``, after the rules every
    trainer follows: ``resume`` xor ``overwrite``; a run there needs one of them; resume needs a run."""
    paths = (out_dir / CONFIG_FILE, out_dir / LOG_FILE, out_dir / CHECKPOINT_FILE, out_dir / MODEL_DIR)
    if resume and overwrite:
        raise LumimvsError("give either resume or overwrite, not both")
    if resume and not paths[0].is_file():
        raise FormatError(paths[0], None, "no such file: nothing to resume (not a training run folder?)")
    if any(p.exists() for p in paths) and not (resume or overwrite):
        raise OutputExistsError(f"{out_dir}: holds a training run; pass --resume to continue it or --overwrite to start over")
    return paths


def clear_run(paths: tuple[Path, Path, Path, Path]) -> None:
    """Delete a run's config, log, checkpoints and model (``overwrite``)."""
    cfg_path, log_path, ckpt_path, model_dir = paths
    for p in (cfg_path, log_path):
        p.unlink(missing_ok=True)
    for d in (ckpt_path.parent, model_dir):
        if d.exists():
            shutil.rmtree(d)


def initial_state(netcfg: NetworkConfig, seed: int, stream: int, ckpt: dict[str, Any] | None, ckpt_path: Path):
    """``(net, numpy rng, torch noise generator, step, phase, optimizer state)``: seeded from ``seed``
    and the trainer's ``stream``, or restored from the checkpoint ``ckpt``."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = FeatureNet(netcfg)
    noise_gen = torch.Generator(device="cpu")
    noise_gen.manual_seed(int(np.random.SeedSequence([seed, stream, 1]).generate_state(1)[0]))
    rng = np.random.default_rng([seed, stream])
    if ckpt is None:
        return net, rng, noise_gen, 0, None, None
    try:
        net.load_state_dict(ckpt["model"], strict=True)
        rng.bit_generator.state = ckpt["numpy_rng"]
        noise_gen.set_state(ckpt["noise_rng"])
    except (RuntimeError, ValueError, TypeError, KeyError) as e:
        raise CheckpointError(ckpt_path, None, f"does not fit this run ({type(e).__name__}: {e})") from None
    return net, rng, noise_gen, int(ckpt["step"]), ckpt["phase"], ckpt.get("optimizer")


def trim_log(log_path: Path, step: int, resume: bool) -> None:
    """On resume, drop the log records past the checkpoint's step (they will be written again)."""
    if resume and log_path.exists():
        keep = []
        for line in log_path.read_text().splitlines():
            try:
                if json.loads(line).get("step", 0) <= step:
                    keep.append(line)
            except json.JSONDecodeError:
                break  # a torn last line
        write_text_atomic(log_path, "".join(line + "\n" for line in keep))
    elif not log_path.exists():
        log_path.write_text("")


def train_phases(net: FeatureNet, cfg, phase_steps: dict[str, int], draw, *, step: int, ckpt_phase: str | None,
                 opt_state, rng: np.random.Generator, noise_gen: torch.Generator, ckpt_path: Path, log_path: Path,
                 ckpt_extra: dict[str, Any], stop_at: int | None, device, progress: bool, desc: str,
                 log_window: list | None = None) -> int:
    """The phase loop every trainer shares; returns the step reached.

    Runs the phases of ``PHASES`` (``phase_steps`` each, one global step count) from ``step`` to the
    end or to ``stop_at``, each with a fresh Adam (``cfg.lr``; restored from ``opt_state`` when
    resuming inside phase ``ckpt_phase``). ``draw()`` gives one batch ``(x (k, 2, ...), view (k, 2, V))``
    as numpy arrays. Logs to ``log_path`` every ``cfg.log_every`` steps, checkpoints (the state plus
    ``ckpt_extra``) every ``cfg.checkpoint_every`` steps, at the end and on Ctrl-C (then raises
    ``KeyboardInterrupt``).
    """
    total = sum(phase_steps.values())
    end_step = total if stop_at is None else min(total, max(int(stop_at), step))
    bounds, s0 = {}, 0
    for ph in PHASES:
        bounds[ph] = (s0, s0 + phase_steps[ph])
        s0 += phase_steps[ph]
    current = {"phase": ckpt_phase or PHASES[0], "opt": None, "step": step}

    def checkpoint():
        opt = current["opt"]
        save_checkpoint(ckpt_path, {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **ckpt_extra,
            "step": current["step"], "phase": current["phase"],
            "model": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
            "optimizer": None if opt is None else opt.state_dict(),
            "numpy_rng": rng.bit_generator.state, "noise_rng": noise_gen.get_state(),
            # the log record being summed, so that a resumed run writes the records of an uninterrupted one
            "log_window": [win_loss, win_main, win_n],
            "saved": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        })

    bar = None
    if progress and step < end_step:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=step, unit="step", dynamic_ncols=True, desc=desc)
    win_loss, win_main, win_n = log_window if log_window else (0.0, 0.0, 0)
    win_t0, start_step = time.perf_counter(), step
    try:
        with _DeferredInterrupt() as intr, open(log_path, "a") as log:
            for ph in PHASES:
                lo, hi = bounds[ph]
                if step >= hi or step >= end_step:
                    continue
                opt = _make_optimizer(_phase_params(net, ph, cfg.freeze_patterns), cfg.lr)
                if opt_state is not None and ckpt_phase == ph and step > lo:
                    opt.load_state_dict(opt_state)
                opt_state = None
                current.update(phase=ph, opt=opt)
                while step < min(hi, end_step):
                    x, v = draw()
                    loss, main = _phase_loss(net, ph, torch.from_numpy(x).to(device), torch.from_numpy(v).to(device), cfg)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    step += 1
                    current["step"] = step
                    lv, mv = loss.item(), main.item()
                    if not math.isfinite(lv):
                        raise LumimvsError(f"training diverged at step {step} (phase {ph}): loss is {lv}; "
                                           f"the last good state is {ckpt_path}")
                    win_loss, win_main, win_n = win_loss + lv, win_main + mv, win_n + 1
                    if step % cfg.log_every == 0 or step == hi or step == end_step:
                        dt = time.perf_counter() - win_t0
                        rec = {"step": step, "phase": ph, "loss": win_loss / win_n, "l_main": win_main / win_n,
                               "steps_per_s": win_n / dt if dt > 0 else None, "n": win_n,
                               "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
                        log.write(json.dumps(rec) + "\n")
                        log.flush()
                        if bar is not None:
                            bar.set_postfix(phase=ph, loss=f"{rec['loss']:.2f}",
                                            steps_s=f"{rec['steps_per_s']:.1f}" if rec["steps_per_s"] else "-")
                        win_loss, win_main, win_n, win_t0 = 0.0, 0.0, 0, time.perf_counter()
                    if bar is not None:
                        bar.update(1)
                    if step % cfg.checkpoint_every == 0:
                        checkpoint()
                    if intr.hit:
                        raise _CleanStop
        # a resume of finished training (killed while writing the model) keeps the checkpoint it has
        if step > start_step or not ckpt_path.exists():
            checkpoint()
    except _CleanStop:
        checkpoint()
        raise
    finally:
        if bar is not None:
            bar.close()
    return step


def run(config: TrainConfig, out_dir: str | Path, resume: bool = False, overwrite: bool = False,
        progress: bool = True, stop_at: int | None = None) -> Path:
    """Train a model as ``config`` says into the run folder ``out_dir``; returns ``out_dir``.

    Args:
        config: the run's configuration (resolved against the rig and saved as ``config.json``).
        out_dir: the run folder (created).
        resume: continue the run in ``out_dir`` from ``checkpoints/last.pt`` (``CheckpointError`` if
            it is missing). The configuration must be the run's, except for ``RUNTIME_FIELDS``
            (``ConfigMismatchError`` otherwise).
        overwrite: delete an existing run in ``out_dir`` (its config, log, checkpoints, model) first.
        progress: show a tqdm progress bar (loss, phase, steps/s) on stderr.
        stop_at: stop after this global step (a checkpoint is written, no model): for training in
            time slices; continue with ``resume=True``.

    The final model is written to ``out_dir/model`` once all steps are done, with a card holding
    the rig fingerprint and name, the configuration, the steps per phase and the held-out L_main.
    Ctrl-C stops after the current step, writes a checkpoint and raises ``KeyboardInterrupt``.

    Raises:
        OutputExistsError: ``out_dir`` holds a run and neither ``resume`` nor ``overwrite`` is given.
        ConfigMismatchError, CheckpointError, FormatError, RigError: see above.
    """
    out_dir = Path(out_dir)
    cfg_path, log_path, ckpt_path, model_dir = paths = run_paths(out_dir, resume, overwrite)

    rig = resolve_rig(config.rig)
    cfg = config.resolved(rig)
    device = resolve_device(cfg.device)  # before anything is written
    doc = {"format": CONFIG_FORMAT, "version": 1, "config": cfg.to_dict(), "rig_name": rig.name,
           "rig_fingerprint": rig.fingerprint()}

    ckpt = None
    if resume:
        saved = _read_run_config(cfg_path)
        _check_same_config(cfg_path, saved["config"], doc["config"], "configuration")
        if saved.get("rig_fingerprint") != doc["rig_fingerprint"]:
            raise ConfigMismatchError(f"{cfg_path}: the run was trained on rig {saved.get('rig_name')!r} "
                                      f"(fingerprint {saved.get('rig_fingerprint')}), not on {rig.name!r} "
                                      f"(fingerprint {doc['rig_fingerprint']}); was its rig.json changed?")
        if not ckpt_path.exists():  # resuming from step 0 would silently rewrite the run's log
            raise CheckpointError(ckpt_path, None, "no such file: nothing to resume from (the run stopped before "
                                  "its first checkpoint, or the file was removed); start over with --overwrite")
        ckpt = load_checkpoint(ckpt_path)
        _check_same_config(ckpt_path, ckpt["config"], doc["config"], "configuration")
    if cfg.init is not None:  # which weights the run started from, fixed when it first starts
        doc["init_model"] = saved["init_model"] if resume and "init_model" in saved else _init_record(cfg.init, cfg.network)
    if overwrite:  # only once every check has passed
        clear_run(paths)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(cfg_path, doc)

    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)

    net, rng, noise_gen, step, ckpt_phase, opt_state = initial_state(cfg.network, cfg.seed, _TRAIN_STREAM, ckpt, ckpt_path)
    if ckpt is None and cfg.init is not None:
        _load_init(net, cfg, doc["init_model"])
    if cfg.freeze_patterns:  # no gradient for them at all: their backward is a (batch x LEDs) product
        for layer in (net.sensitive_patterns, net.insensitive_patterns):
            if layer is not None:
                layer.requires_grad_(False)
    net.to(device)
    net.set_generator(noise_gen)
    net.train()
    trim_log(log_path, step, resume)

    buf = np.empty((2 * cfg.k, 1, rig.n_leds), np.float32)
    sampling = SamplingConfig(occlusion=float(cfg.occlusion), metal_share=float(cfg.metal_share),
                              max_pair_angle=None if cfg.max_pair_angle is None else float(cfg.max_pair_angle),
                              cluster_size=int(cfg.cluster_size), cluster_radius=float(cfg.cluster_radius),
                              led_gain_sigma=float(cfg.led_gain_sigma), view_gain_sigma=float(cfg.view_gain_sigma),
                              interreflection=float(cfg.interreflection),
                              interreflection_strength=float(cfg.interreflection_strength))

    def draw():
        batch = sample_training_batch(rig, cfg.k, rng, sampling, out=buf)
        return batch.lumitexels, batch.view_spec

    phase_steps = cfg.phase_steps()
    total = cfg.total_steps
    step = train_phases(net, cfg, phase_steps, draw, step=step, ckpt_phase=ckpt_phase, opt_state=opt_state,
                        rng=rng, noise_gen=noise_gen, ckpt_path=ckpt_path, log_path=log_path,
                        ckpt_extra={"config": doc["config"], "rig_fingerprint": doc["rig_fingerprint"]},
                        stop_at=stop_at, device=device, progress=progress, desc="train",
                        log_window=(ckpt or {}).get("log_window"))
    if step < total:
        return out_dir

    _save_final(net, rig, cfg, doc, phase_steps, step, model_dir, device)
    return out_dir


def _init_record(spec: str, netcfg: NetworkConfig) -> dict[str, Any]:
    """What the model folder ``spec`` is (path, weights checksum, steps, held-out loss, from its card),
    checked before the run writes anything: ``FormatError`` naming its card if its network is not
    ``netcfg``."""
    from lumimvs.model.network import read_model_card

    folder = resolve_model_dir(spec)
    card = read_model_card(folder)
    want, have = netcfg.to_dict(), card["config"]
    diff = sorted(k for k in want if k not in ("noise_sigma", "sensor_noise") and want[k] != have.get(k))
    if diff:
        raise FormatError(folder / "model.json", "config", "its network is not this run's ("
                          + "; ".join(f"{k}: {have.get(k)!r} there, {want[k]!r} here" for k in diff[:4]) + ")")
    return {"model": str(spec), **{key: card.get(key) for key in ("weights_sha256", "steps", "heldout_loss", "trained")}}


def _load_init(net: FeatureNet, cfg: TrainConfig, record: dict[str, Any]) -> None:
    """Start ``net`` from the weights of the model folder ``cfg.init``; ``FormatError`` naming its
    card if they are not the weights the run recorded (``_init_record``)."""
    folder = resolve_model_dir(cfg.init)
    src = load_model(folder)
    if src.card.get("weights_sha256") != record.get("weights_sha256"):
        raise FormatError(folder / "model.json", "weights_sha256", f"is not the {record.get('weights_sha256')!r} "
                          "this run started from (the model was replaced since); start a new run")
    net.load_state_dict(src.state_dict(), strict=True)


def _save_final(net, rig, cfg, doc, phase_steps, step, model_dir, device, snapshot_of=None) -> Path:
    """Evaluate ``net`` on the held-out set and save it with its card."""
    net.eval()
    ev = evaluate_model(net, rig, n_batches=cfg.eval_batches, k=cfg.k, seed=EVAL_SEED, device=device)
    done = {}
    left = step
    for ph in PHASES:  # steps done per phase
        done[ph] = min(left, phase_steps[ph])
        left -= done[ph]
    card = {
        "rig_fingerprint": rig.fingerprint(), "rig_name": rig.name, "rig_spec": cfg.rig,
        "train_config": doc["config"], "steps": {**done, "total": step},
        "heldout_loss": {key: ev[key] for key in ("l_main", "stderr", "k", "batches", "seed")},
        "trained": datetime.date.today().isoformat(),
    }
    if "init_model" in doc:
        card["init_model"] = doc["init_model"]
        init_steps = doc["init_model"].get("steps") or {}
        before = init_steps.get("total_with_init", init_steps.get("total"))  # a fine-tune of a fine-tune counts both
        if isinstance(before, int):  # the fine-tuned model's whole training, its init's steps included
            card["steps"]["total_with_init"] = before + step
    if snapshot_of is not None:
        card["snapshot_of"] = {"run": str(snapshot_of), "planned_steps": {**phase_steps, "total": cfg.total_steps}}
    net.to("cpu")
    return save_model(net, model_dir, card, overwrite=True)


def export_snapshot(run_dir: str | Path, out_dir: str | Path, overwrite: bool = False) -> Path:
    """Save the model of a run's latest checkpoint (mid-training) as a model folder with a card
    (steps done so far, held-out L_main, ``snapshot_of`` naming the run). The run itself is untouched
    and can be resumed."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    if (out_dir / "model.json").exists() and not overwrite:
        raise OutputExistsError(f"{out_dir}: holds a model; pass --overwrite to replace it")
    cfg = read_run_config(run_dir)
    rig = resolve_rig(cfg.rig)
    cfg = cfg.resolved(rig)
    doc = _read_run_config(run_dir / CONFIG_FILE)
    ckpt = load_checkpoint(run_dir / CHECKPOINT_FILE)
    net = FeatureNet(cfg.network)
    try:
        net.load_state_dict(ckpt["model"], strict=True)
    except (RuntimeError, KeyError) as e:
        raise CheckpointError(run_dir / CHECKPOINT_FILE, None, f"does not fit this run ({e})") from None
    _save_final(net, rig, cfg, doc, cfg.phase_steps(), int(ckpt["step"]), out_dir, torch.device("cpu"), snapshot_of=run_dir)
    return out_dir
