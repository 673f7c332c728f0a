"""Training the raw-input network for a DiLiGenT-MV object (paper, "Implementation Details", 2nd paragraph).

DiLiGenT-MV has no programmable lighting: every view is photographed under 96 calibrated
directional lights fixed to the camera. The network therefore takes the raw measurement vector
(all of the object's lights, or a fixed subset, see ``light_subset``) in both branches, without
pattern layers (``NetworkConfig.raw_inputs``).

Training samples are rendered for *this* dataset: a random surface point (position in the box
around the object's bounding sphere estimated from the masks, normal on the sphere, GGX material drawn like the lightstage
trainer's, ``lumimvs.render.sampling.sample_points``) is seen from two of the dataset's views where
it faces the camera. Per view it is turned into that view's camera frame with the calibrated
``Rc_i, Tc_i`` and lit by that view's light directions and intensities: the raw photo value of
light ``l`` and colour channel ``c`` is ``E_lc f(w_l, w_o) max(0, n . w_l)``; the reader divides
every photo by its light's intensity, so the network's input (and the sample) is
``f(w_l, w_o) max(0, n . w_l)``: the intensities cancel exactly (the multiplicative training noise
commutes with the division; saturated pixels, where they would not cancel, are not modelled). The
channel ``c`` is drawn per point: the network is applied per colour channel, on grey values. The
view specification is ``[cos theta_i, sin theta_i]`` with the turntable angle ``theta_i`` derived
from the camera poses (``DiligentObject.view_angles``). The network's multiplicative training
noise is ``N(1, noise_sigma)`` with ``noise_sigma = 0.05`` by default (real photos are noisier than
the lightstage's 1 %).

The run folder and its conventions are the lightstage trainer's (``lumimvs.train.trainer``):
``config.json``, ``log.jsonl``, ``checkpoints/last.pt`` (model, optimiser, step, both RNG states;
``--resume`` continues exactly on the same device and thread count), ``model/`` at the end with a
held-out L_main (on a fixed seeded set of this dataset's samples) and the dataset's fingerprint.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lumimvs.datasets.diligent_mv import DiligentObject, open_object
from lumimvs.datasets.diligent_synth import directional_radiance
from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.files import write_json_atomic
from lumimvs.model.loss import e1_loss
from lumimvs.model.network import FeatureNet, NetworkConfig, save_model
from lumimvs.render.sampling import SamplingConfig, sample_points
from lumimvs.train.trainer import (
    ConfigMismatchError,
    _check_same_config,
    clear_run,
    initial_state,
    load_checkpoint,
    resolve_device,
    run_paths,
    train_phases,
    trim_log,
)

CONFIG_FORMAT = "lumimvs.diligent-train-config"
_TRAIN_STREAM = 0xD1A1
_EVAL_STREAM = 0xD1E7
EVAL_SEED = 20211011
#: Light counts of the paper's sweep (fig:curve, fig:4lights); any 1..96 is accepted.
SWEEP_LIGHTS = (96, 48, 24, 12, 8, 4)


def light_subset(light_dirs: np.ndarray, n: int) -> np.ndarray:
    """A fixed, documented subset of ``n`` lights: sorted 0-based indices.

    Greedy farthest-point selection on the light directions (of view 1): start with the light
    closest to the viewing axis, then repeatedly add the light whose smallest angle to the chosen
    ones is largest (ties: the lower index). ``n = len(light_dirs)`` gives all lights.
    """
    d = np.asarray(light_dirs, dtype=np.float64)
    L = len(d)
    if not 1 <= n <= L:
        raise LumimvsError(f"--lights {n}: need 1..{L}")
    if n == L:
        return np.arange(L)
    chosen = [int(np.argmax(-d[:, 2]))]  # OpenCV frame: the axis towards the camera is -z
    best = d @ d[chosen[0]]              # cosine to the nearest chosen light
    while len(chosen) < n:
        j = int(np.argmin(best))
        chosen.append(j)
        best = np.maximum(best, d @ d[j])
    return np.sort(np.array(chosen))


@dataclass
class DiligentSetup:
    """What training needs from a dataset object: cameras, lights, view specifications, extent."""

    R: np.ndarray            # (V, 3, 3) cam_from_object
    t: np.ndarray            # (V, 3)
    light_dirs: np.ndarray   # (V, n, 3) OpenCV camera frame, the chosen lights
    intensities: np.ndarray  # (V, n, 3)
    view_spec: np.ndarray    # (V, 2)
    bounds: np.ndarray       # (2, 3) mm, object frame: the box around the object's sphere from the masks
    lights: np.ndarray       # (n,) 0-based indices into the dataset's 96 lights

    @classmethod
    def from_object(cls, obj: DiligentObject, n_lights: int = 96) -> DiligentSetup:
        from lumimvs.datasets.reconstruct import object_sphere

        idx = light_subset(obj.views[0].light_dirs, n_lights)
        # the positions' extent comes from the masks, not from the ground-truth mesh, so that
        # nothing of the evaluation's reference enters training
        c, r = object_sphere(obj, [obj.mask(v) for v in range(obj.num_views)])
        return cls(np.stack([v.R for v in obj.views]), np.stack([v.t for v in obj.views]),
                   np.stack([v.light_dirs[idx] for v in obj.views]),
                   np.stack([v.light_intensities[idx] for v in obj.views]),
                   obj.view_specs(), np.stack([c - r, c + r]), idx)

    @property
    def centers(self) -> np.ndarray:
        return -np.einsum("vji,vj->vi", self.R, self.t)

    def fingerprint(self) -> str:
        """Hash of the cameras, lights and extent (rounded to 1e-9), to refuse resuming on other data."""
        h = hashlib.sha256()
        for a in (self.R, self.t, self.light_dirs, self.intensities, self.bounds):
            h.update(np.round(np.asarray(a, dtype=np.float64), 9).tobytes())
        h.update(self.lights.astype(np.int64).tobytes())
        return h.hexdigest()[:16]


@dataclass
class DiligentBatch:
    x: np.ndarray       # (k, 2, n) float32 measurements (divided by the light intensities)
    view_spec: np.ndarray  # (k, 2, 2) float32
    views: np.ndarray   # (k, 2) view indices
    channel: np.ndarray  # (k,) colour channel


def sample_diligent_batch(setup: DiligentSetup, k: int, rng: np.random.Generator,
                          sampling: SamplingConfig | None = None) -> DiligentBatch:
    """``k`` random points, each seen from two of the dataset's views (facing the camera in both)."""
    sampling = sampling or SamplingConfig(working_volume=tuple(map(tuple, setup.bounds)))
    V = len(setup.R)
    centers = setup.centers
    pts_list, views_list, need = [], [], k
    while need > 0:
        pts = sample_points(rng, need, None, sampling)
        vis = np.einsum("pk,vpk->pv", pts.normal, centers[:, None, :] - pts.position[None]) > 0
        order = np.argsort(~vis + rng.uniform(0, 0.5, size=vis.shape), axis=1)  # visible first, random order
        ok = np.flatnonzero(vis.sum(1) >= 2)
        pts_list.append(pts.take(ok))
        views_list.append(order[ok, :2])
        need -= len(ok)
    fields = ("position", "normal", "tangent", "rho_d", "rho_s", "alpha_x", "alpha_y")
    P = type(pts_list[0])(*(np.concatenate([getattr(p, f) for p in pts_list]) for f in fields))
    views = np.concatenate(views_list)
    channel = rng.integers(0, 3, size=k)
    n = setup.light_dirs.shape[1]
    x = np.empty((k, 2, n), np.float32)
    for j in range(2):
        for v in range(V):
            sel = np.flatnonzero(views[:, j] == v)
            if not len(sel):
                continue
            R, t = setup.R[v], setup.t[v]
            p_c = P.position[sel] @ R.T + t
            wo = -p_c / np.linalg.norm(p_c, axis=1, keepdims=True)
            rad = directional_radiance(P.normal[sel] @ R.T, P.tangent[sel] @ R.T, wo, P.rho_d[sel, None],
                                       P.rho_s[sel], P.alpha_x[sel], P.alpha_y[sel], setup.light_dirs[v])[..., 0]
            # the raw photo value is E_lc * rad; the reader divides it by E_lc, so the network sees rad
            x[sel, j] = rad
    return DiligentBatch(x, setup.view_spec[views].astype(np.float32), views, channel)


@dataclass
class DiligentTrainConfig:
    """Everything that determines a DiLiGenT-MV training run (saved as ``RUN/config.json``)."""

    root: str = ""
    """The DiLiGenT-MV root (holding ``mvpmsData/``)."""
    object: str = "bear"
    lights: int = 96
    """Number of lights used (a fixed subset, ``light_subset``)."""
    steps_sensitive: int = 20_000
    steps_insensitive: int = 20_000
    steps_joint: int = 60_000
    k: int = 25
    lr: float = 1e-4
    lam: float = 3.0
    reg_kind: str = "fro"
    noise_sigma: float = 0.05
    seed: int = 0
    network: dict | None = None
    """Overrides of ``NetworkConfig`` fields (``raw_inputs`` and ``noise_sigma`` are set here)."""
    checkpoint_every: int = 1000
    log_every: int = 100
    eval_batches: int = 50
    device: str = "auto"
    threads: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "<diligent train config>") -> DiligentTrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        if not isinstance(d, dict):
            raise FormatError(source, None, "expected an object")
        unknown = sorted(set(d) - known)
        if unknown:
            raise FormatError(source, unknown[0], f"unknown field (known: {sorted(known)})")
        return cls(**d)

    def network_config(self) -> NetworkConfig:
        net = dict(self.network or {})
        net.update(raw_inputs=int(self.lights), noise_sigma=float(self.noise_sigma), n_leds=None)
        try:
            return NetworkConfig.from_dict(net)
        except (FormatError, TypeError) as e:
            raise FormatError("<diligent train config>", "network", str(e)) from None

    def phase_steps(self) -> dict[str, int]:
        s = {"sensitive": self.steps_sensitive, "insensitive": self.steps_insensitive, "joint": self.steps_joint}
        if self.network_config().branch != "both":
            s["sensitive"] = s["insensitive"] = 0
        return s


RUNTIME_FIELDS = ("device", "threads", "checkpoint_every", "log_every", "root")


def _comparable(d):
    # the root may move (another mount point); the dataset itself is checked by its fingerprint
    return {k: v for k, v in d.items() if k not in RUNTIME_FIELDS}


def heldout_loss(net: FeatureNet, setup: DiligentSetup, n_batches: int, k: int, device) -> dict[str, float]:
    """Mean L_main over a fixed seeded set of this dataset's samples (no training noise)."""
    rng = np.random.default_rng([EVAL_SEED, _EVAL_STREAM])
    was = net.training
    net.eval()
    losses = []
    try:
        with torch.no_grad():
            for _ in range(n_batches):
                b = sample_diligent_batch(setup, k, rng)
                h = net(torch.from_numpy(b.x).to(device), torch.from_numpy(b.view_spec).to(device))
                losses.append(float(e1_loss(h[:, 0], h[:, 1])))
    finally:
        net.train(was)
    arr = np.array(losses)
    return {"l_main": float(arr.mean()), "stderr": float(arr.std(ddof=1) / math.sqrt(len(arr))) if len(arr) > 1 else float("nan"),
            "k": int(k), "batches": int(n_batches), "seed": EVAL_SEED}


def input_median(setup: DiligentSetup, n: int = 4000) -> float:
    """Median over training samples of the mean measurement over the lights.

    Saved in the model card; ``lumimvs diligent reconstruct`` scales the photos so that their own
    median (over the object's pixels and colour channels) matches it, since the intensity-sensitive
    branch has only seen values of this range and photos carry an unknown exposure.
    """
    b = sample_diligent_batch(setup, n, np.random.default_rng([EVAL_SEED, _EVAL_STREAM, 1]))
    return float(np.median(b.x.mean(axis=2)))


def run(cfg: DiligentTrainConfig, out_dir: str | Path, resume: bool = False, overwrite: bool = False,
        progress: bool = True, stop_at: int | None = None) -> Path:
    """Train the raw-input model for one DiLiGenT-MV object into the run folder ``out_dir``.

    Same contract as ``lumimvs.train.trainer.run`` (``resume``, ``overwrite``, ``stop_at``, Ctrl-C).
    """
    out_dir = Path(out_dir)
    cfg_path, log_path, ckpt_path, model_dir = paths = run_paths(out_dir, resume, overwrite)
    for fld in ("k", "eval_batches"):
        if getattr(cfg, fld) < 2:
            raise FormatError("<diligent train config>", fld, "must be >= 2")
    netcfg = cfg.network_config()
    obj = open_object(cfg.root, cfg.object)
    setup = DiligentSetup.from_object(obj, cfg.lights)
    device = resolve_device(cfg.device)
    doc = {"format": CONFIG_FORMAT, "version": 1, "config": cfg.to_dict(), "dataset_fingerprint": setup.fingerprint(),
           "lights": setup.lights.tolist(), "view_angles": obj.view_angles()[0].tolist()}

    ckpt = None
    if resume:
        try:
            saved = json.loads(cfg_path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise FormatError(cfg_path, None, f"cannot be read as JSON ({e})") from None
        if saved.get("format") != CONFIG_FORMAT:
            raise FormatError(cfg_path, "format", f"expected {CONFIG_FORMAT!r} (a lumimvs diligent train run)")
        _check_same_config(cfg_path, _comparable(saved["config"]), _comparable(doc["config"]), "configuration")
        if saved.get("dataset_fingerprint") != doc["dataset_fingerprint"]:
            raise ConfigMismatchError(f"{cfg_path}: the run was trained on other data (dataset fingerprint "
                                      f"{saved.get('dataset_fingerprint')}, now {doc['dataset_fingerprint']})")
        # load_checkpoint names a missing file: a resume never restarts from step 0 unnoticed
        ckpt = load_checkpoint(ckpt_path)
        _check_same_config(ckpt_path, _comparable(ckpt["config"]), _comparable(doc["config"]), "configuration")
    elif overwrite:
        clear_run(paths)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(cfg_path, doc)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)

    net, rng, noise_gen, step, ckpt_phase, opt_state = initial_state(netcfg, cfg.seed, _TRAIN_STREAM, ckpt, ckpt_path)
    net.to(device)
    net.set_generator(noise_gen)
    net.train()
    trim_log(log_path, step, resume)

    def draw():
        b = sample_diligent_batch(setup, cfg.k, rng)
        return b.x, b.view_spec

    phase_steps = cfg.phase_steps()
    total = sum(phase_steps.values())
    step = train_phases(net, cfg, phase_steps, draw, step=step, ckpt_phase=ckpt_phase, opt_state=opt_state,
                        rng=rng, noise_gen=noise_gen, ckpt_path=ckpt_path, log_path=log_path,
                        ckpt_extra={"config": doc["config"], "dataset_fingerprint": doc["dataset_fingerprint"]},
                        stop_at=stop_at, device=device, progress=progress, desc=f"train {cfg.object}",
                        log_window=(ckpt or {}).get("log_window"))
    if step < total:
        return out_dir

    net.eval()
    ev = heldout_loss(net, setup, cfg.eval_batches, cfg.k, device)
    card = {"dataset": "DiLiGenT-MV", "diligent": {"object": cfg.object, "lights": setup.lights.tolist(),
                                                     "dataset_fingerprint": doc["dataset_fingerprint"],
                                                     "view_angles": doc["view_angles"],
                                                     "input_median": input_median(setup)},
            "train_config": doc["config"], "steps": {**phase_steps, "total": step},
            "heldout_loss": ev, "trained": datetime.date.today().isoformat()}
    net.to("cpu")
    save_model(net, model_dir, card, overwrite=True)
    return out_dir
