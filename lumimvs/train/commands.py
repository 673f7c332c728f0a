"""``lumimvs train``, ``lumimvs evaluate-model`` and ``lumimvs patterns``.

The options of ``train`` are generated from ``TrainConfig`` (and from the fields of
``NetworkConfig`` and ``SensorNoiseConfig`` it takes), those of ``evaluate-model``'s sampler from
``SamplingConfig`` (``lumimvs.cli_config``): a field added with a docstring is an option, typed
and bounded by its field. The tables below only give metavars and the names older than the generator.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import click

from lumimvs.cli_config import ConfigOptions, Preset, field_cli, preset_option, with_values
from lumimvs.cli_types import OUT_DIR
from lumimvs.errors import LumimvsError
from lumimvs.model.network_config import NetworkConfig
from lumimvs.model.sensor_noise import SensorNoiseConfig
from lumimvs.render.sampling import SamplingConfig
from lumimvs.train.config import TrainConfig
from lumimvs.train.tasks.lightstage import SAMPLING_FIELDS

#: Names of the sampler's options, shared by ``train`` (``TrainConfig``) and ``evaluate-model``
#: (``SamplingConfig``, whose fields take the values of ``TrainConfig``'s: their bounds are those).
SAMPLER_NAMES = {
    "max_pair_angle": {"metavar": "DEG"},
    "cluster_radius": {"metavar": "MM"},
    "led_gain_sigma": {"metavar": "SIGMA", "aliases": ["--led-gain"]},
    "led_position_sigma": {"metavar": "MM"},
    "led_size": {"metavar": "MM"},
    "led_size_samples": {"metavar": "N"},
    "view_gain_sigma": {"metavar": "SIGMA", "aliases": ["--view-gain"]},
}
#: The sampler's domain-randomisation fields (printed by ``evaluate-model`` only when given).
RANDOMISATION = ("led_gain_sigma", "led_position_sigma", "led_size", "led_size_samples", "view_gain_sigma",
                 "interreflection", "interreflection_strength", "conductor_share", "conductor_fresnel",
                 "exact_dielectric_share", "coat_share", "coat_brushed_metals", "correlated_masking_share")
#: Names of ``TrainConfig``'s options beyond the generated ones (the bounds are the fields').
TRAIN_NAMES = {
    **SAMPLER_NAMES,
    "rig": {"metavar": "PRESET|RIG.json", "show_default": False},  # a new run names its rig
    "init": {"metavar": "MODEL"},
}
#: ``TrainConfig`` fields set by other options: ``network`` by ``NETWORK``'s, ``sensor_noise`` by ``--noise``.
TRAIN_EXCLUDE = ("network", "sensor_noise")
#: Metavars and the older names of the physical-noise options.
NOISE_NAMES = {
    "full_well": {"metavar": "E"},
    "read_noise": {"metavar": "E"},
    "relative_sigma": {"metavar": "SIGMA", "aliases": ["--relative-noise"]},
    "gain_sigma": {"metavar": "SIGMA", "aliases": ["--gain-noise"]},
}

TRAIN = ConfigOptions(TrainConfig, exclude=TRAIN_EXCLUDE, overrides=TRAIN_NAMES)
NETWORK = ConfigOptions(NetworkConfig, prefix="network_", only=("m_sensitive", "m_insensitive", "branch"))
NOISE = ConfigOptions(SensorNoiseConfig, prefix="noise_", overrides=NOISE_NAMES,
                      help_prefix="Physical noise (--noise physical): ")
SAMPLER = ConfigOptions(SamplingConfig, only=SAMPLING_FIELDS,
                        overrides={f: {**field_cli(TrainConfig, f), **SAMPLER_NAMES.get(f, {})} for f in SAMPLING_FIELDS})

#: ``lumimvs train --preset NAME``: the training recipes of the README and docs/results.md.
TRAIN_PRESETS = {
    "paper": Preset("the paper's training on its rig, 100K + 100K + 300K steps at k = 25, lr 1e-4, lambda 3",
                    {"rig": "lightstage-paper", "steps_sensitive": 100_000, "steps_insensitive": 100_000,
                     "steps_joint": 300_000, "k": 25, "lr": 1e-4, "lam": 3.0}),
    "quick": Preset("a short smoke run on the small rig lightstage-lite, 100 + 100 + 300 steps, 20 held-out batches",
                    {"rig": "lightstage-lite", "steps_sensitive": 100, "steps_insensitive": 100, "steps_joint": 300,
                     "eval_batches": 20, "checkpoint_every": 100, "log_every": 50}),
    "finetune-metal": Preset("the brushed-metal fine-tune of docs/results.md: from the shipped model, a quarter "
                             "of the points brushed metals, 400K joint steps",
                             {"rig": "lightstage-paper", "init": "default", "metal_share": 0.25,
                              "steps_sensitive": 0, "steps_insensitive": 0, "steps_joint": 400_000}),
}


def _rig_for_model(model_dir: Path, card: dict, rig_spec: str | None):
    """The rig to use a model with: ``--rig`` if given, else the card's (a preset or an existing rig.json)."""
    from lumimvs.rig import PRESETS, load_rig

    if rig_spec is not None:
        return load_rig(rig_spec)
    for cand in (card.get("rig_spec"), card.get("rig_name")):
        if isinstance(cand, str) and (cand in PRESETS or Path(cand).is_file()):
            return load_rig(cand)
    raise LumimvsError(f"{model_dir / 'model.json'}: the model's rig {card.get('rig_name')!r} is not a preset "
                       "and its rig.json is not at hand; pass --rig RIG.json")


def _model_folder(path) -> Path:
    """A model folder, a training run folder (RUN -> RUN/model) or ``default`` (the shipped model)."""
    from lumimvs.model.network import resolve_model_dir

    return resolve_model_dir(path)


def _load(model_dir: Path, rig_spec: str | None):
    from lumimvs.model import load_model, read_model_card

    model_dir = _model_folder(model_dir)
    card = read_model_card(model_dir)
    rig = _rig_for_model(model_dir, card, rig_spec)
    return load_model(model_dir, rig=rig), rig


def _noise_options(f):
    """``--noise`` and the physical-noise options (``SensorNoiseConfig``'s), shared by ``train`` and
    ``evaluate-model``."""
    f = NOISE(f)
    return click.option("--noise", "noise_kind", type=click.Choice(["multiplicative", "physical"]), default=None,
                        help="Measurement noise: 'multiplicative' (train: N(1, 1 %) on the measurements, the paper's; "
                             "evaluate-model: none) or 'physical' (noisy pos/neg photos rebuilt; "
                             "lumimvs.model.sensor_noise).")(f)


def _sensor_noise(noise_kind, base, given):
    """The ``SensorNoiseConfig`` the options ask for (``None``: multiplicative), starting from ``base``
    (a run's saved one, or ``None``) with ``given`` (``{field: value}``) on top; a physical-noise
    option without physical noise is a usage error."""
    physical = noise_kind == "physical" or (noise_kind is None and base is not None)
    if not physical:
        if given:
            raise click.UsageError(f"{NOISE.flag(sorted(given)[0])} needs --noise physical")
        return None
    d = {**(base.to_dict() if base is not None else {}), **given}
    try:
        return SensorNoiseConfig.from_dict(d, "--noise physical")
    except LumimvsError as e:
        raise click.UsageError(str(e)) from None


def train_config(out: Path, *, resume: bool = False, preset: str | None = None, steps: int | None = None,
                 fields: dict | None = None, network: dict | None = None, noise_kind: str | None = None,
                 noise: dict | None = None) -> TrainConfig:
    """The ``TrainConfig`` of ``lumimvs train``: the run's saved one (``resume``) or the defaults, then
    the preset's values, then the options (``fields``: ``TrainConfig``'s, ``network``: ``NetworkConfig``'s,
    ``noise``: ``SensorNoiseConfig``'s, each ``{field: value}`` of those given)."""
    from lumimvs.train.trainer import read_run_config

    fields, network = dict(fields or {}), dict(network or {})
    preset_values = TRAIN_PRESETS[preset].values if preset else {}
    base = read_run_config(out) if resume else TrainConfig()
    if not resume and "rig" not in fields and "rig" not in preset_values:
        raise click.UsageError("--rig is required for a new run")
    if preset_values:
        base = TrainConfig.from_dict(with_values(base.to_dict(), preset_values))
    d = base.to_dict()
    net = {**(d["network"] or {}), **network}
    branch = network.get("branch")
    if not resume and branch in ("sensitive", "insensitive"):
        net.setdefault("m_insensitive" if branch == "sensitive" else "m_sensitive", 0)
    if "init" in fields and not resume:  # a fine-tune's network is its init model's, unless the options say otherwise
        net = {**_init_network_shape(fields["init"]), **net}
    d["network"] = net or None
    if "init" in fields:  # before the split: a fine-tune's --steps all go to the joint phase
        d["init"] = fields["init"]
        if steps is None:  # and so do the default steps: a phase not given does not pre-train a branch again
            steps = d["steps_sensitive"] + d["steps_insensitive"] + d["steps_joint"]
    if steps is not None:
        d.update(_split(steps, net.get("branch", "both"), d.get("init")))
    d.update(fields)
    sensor = _sensor_noise(noise_kind, base.sensor_noise, dict(noise or {}))
    d["sensor_noise"] = None if sensor is None else sensor.to_dict()
    return TrainConfig.from_dict(d)


def _init_network_shape(spec: str) -> dict:
    """The measurement split and branch of the model ``spec`` (its card) where they differ from
    ``NetworkConfig``'s defaults; ``{}`` where the card cannot be read (the run's own check of the
    init model then says why)."""
    from lumimvs.model.network import read_model_card, resolve_model_dir

    try:
        have = read_model_card(resolve_model_dir(spec)).get("config") or {}
    except (LumimvsError, OSError):
        return {}
    default = {f.name: f.default for f in dataclasses.fields(NetworkConfig)}
    return {k: have[k] for k in ("m_sensitive", "m_insensitive", "branch") if k in have and have[k] != default[k]}


def _split(steps: int, branch: str, init) -> dict[str, int]:
    """``--steps N`` per phase: 1:1:3 (``PHASE_SHARES``) from scratch, all joint for a fine-tune or one branch."""
    from lumimvs.train.config import split_steps

    if init is not None:
        return {"steps_sensitive": 0, "steps_insensitive": 0, "steps_joint": steps}
    return split_steps(steps, branch)


def register(cli: click.Group) -> None:
    """Add the training-stage commands to the ``lumimvs`` group."""

    @cli.command("train")
    @click.option("--out", type=OUT_DIR, required=True, help="Run folder.")
    @preset_option(TRAIN_PRESETS, "training recipe")
    @click.option("--steps", type=click.IntRange(min=1), default=None,
                  help="Total steps, split 1:1:3 over the phases like the paper's 100K+100K+300K "
                       "(a single-branch model or a fine-tune, --init: all joint); --steps-sensitive, "
                       "--steps-insensitive and --steps-joint override its split (a fine-tune's phases not given: 0). "
                       "Default: the paper's 500K.")
    @TRAIN
    @NETWORK
    @_noise_options
    @click.option("--resume", is_flag=True, help="Continue the run in --out exactly where its checkpoint stopped.")
    @click.option("--overwrite", is_flag=True, help="Delete the run in --out and start over.")
    @click.option("--stop-at", type=click.IntRange(min=0), default=None, metavar="STEP",
                  help="Stop after this global step with a checkpoint and no model (training in time slices); "
                       "continue with --resume.")
    @click.option("--ddp", is_flag=True,
                  help="Data-parallel under torchrun (gloo on the CPU, nccl on CUDA): each rank draws its own samples, "
                       "gradients are averaged (effective batch: ranks x k), rank 0 writes the run; "
                       "a resume needs the same number of ranks.")
    @click.option("--quiet", is_flag=True, help="No progress bar.")
    def train(out, preset, steps, noise_kind, resume, overwrite, stop_at, ddp, quiet, **params):
        """Train the photometric feature transform for a rig (pre-train each branch, then jointly).

        A new run needs --rig (or a --preset that names one); --resume takes everything from the run.
        Writes RUN/config.json, RUN/log.jsonl, RUN/checkpoints/last.pt and, at the end, the model
        RUN/model (with its held-out L_main). Ctrl-C stops after the current step and saves a
        checkpoint; continue with --resume. Data-parallel: torchrun --nproc-per-node N -m lumimvs.train
        (the same options; --ddp implied).
        """
        from lumimvs.train.distributed import SINGLE, init_from_env
        from lumimvs.train.trainer import run

        if resume and overwrite:
            raise click.UsageError("give either --resume or --overwrite, not both")
        cfg = train_config(out, resume=resume, preset=preset, steps=steps, fields=TRAIN.take(params),
                           network=NETWORK.take(params), noise_kind=noise_kind, noise=NOISE.take(params))
        dist = init_from_env(cfg.device) if ddp else SINGLE
        try:
            run_dir = run(cfg, out, resume=resume, overwrite=overwrite, progress=not quiet, stop_at=stop_at, dist=dist)
        except KeyboardInterrupt:
            if dist.is_main:
                click.echo(f"interrupted; checkpoint in {out / 'checkpoints' / 'last.pt'}; continue with "
                           f"lumimvs train --out {out} --resume", err=True)
            raise click.exceptions.Abort() from None
        finally:
            dist.close()
        model = run_dir / "model" / "model.json"
        if model.is_file() and dist.is_main:
            card = json.loads(model.read_text())
            h = card.get("heldout_loss", {})
            click.echo(f"wrote {run_dir / 'model'}: held-out L_main {h.get('l_main', float('nan')):.2f} "
                       f"+- {h.get('stderr', float('nan')):.2f} (k = {h.get('k')}, {h.get('batches')} batches)")

    @cli.command("evaluate-model")
    @click.option("--model", "model_dir", default="default", show_default=True,
                  help="Model folder, a training run folder (its model/), or 'default' (the shipped model).")
    @click.option("--rig", "rig_spec", metavar="PRESET|RIG.json", default=None,
                  help="Rig (default: the model's, if it is a preset or its rig.json exists).")
    @click.option("--batches", type=click.IntRange(min=2), default=200, show_default=True, help="Held-out batches.")
    @click.option("--k", type=click.IntRange(min=2), default=25, show_default=True, help="Point pairs per batch.")
    @click.option("--branch", type=click.Choice(["sensitive", "insensitive", "both"]), default=None,
                  help="Score one branch's code (default: the model's output).")
    @click.option("--device", default="cpu", show_default=True, help="cpu or cuda[:N].")
    @SAMPLER
    @_noise_options
    @click.option("--json", "as_json", is_flag=True, help="Print the result as JSON (the last line).")
    def evaluate_model_cmd(model_dir, rig_spec, batches, k, branch, device, noise_kind, as_json, **params):
        """Held-out L_main of a model (the paper's Table 1; uninformative features: about 80.5 at k = 25).

        The sampler's options default to the paper's measure (no occluder, no metals, any pair, single points)."""
        from lumimvs.train.evaluate import evaluate_model
        from lumimvs.train.trainer import resolve_device

        given = SAMPLER.take(params)
        noise = _sensor_noise(noise_kind, None, NOISE.take(params))
        sampling = SamplingConfig(**given)
        randomisation = {key: given[key] for key in RANDOMISATION if key in given}
        net, rig = _load(model_dir, rig_spec)
        dev = resolve_device(device)
        try:
            res = evaluate_model(net.to(dev), rig, n_batches=batches, k=k, branch=branch, device=dev,
                                 sampling=sampling, sensor_noise=noise)
        except ValueError as e:
            raise LumimvsError(f"{model_dir}: {e}") from None
        s = sampling
        res["model"] = str(model_dir)
        res.update(occlusion=s.occlusion, metal_share=s.metal_share, max_pair_angle=s.max_pair_angle,
                   cluster_size=s.cluster_size, cluster_radius=s.cluster_radius, **randomisation)
        if as_json:
            click.echo(json.dumps(res))
        else:
            click.echo(f"L_main = {res['l_main']:.2f} +- {res['stderr']:.2f} (k = {k}, {batches} batches, "
                       f"branch {res['branch']}, rig {rig.name}, occlusion {s.occlusion:g}, metal share {s.metal_share:g}"
                       + (f", pairs within {s.max_pair_angle:g} deg" if s.max_pair_angle is not None else "")
                       + (f", clusters of {s.cluster_size} within {s.cluster_radius:g} mm" if s.cluster_size > 1 else "")
                       + (f", physical noise {noise.to_dict()}" if noise is not None else "")
                       + "".join(f", {key} {val:g}" for key, val in randomisation.items()) + ")"
                       + (f"; consistency {res['consistency']:.4f} +- {res['consistency_stderr']:.4f}" if "consistency" in res else ""))

    @cli.command("snapshot")
    @click.option("--run", "run_dir", type=click.Path(path_type=Path), required=True, help="Training run folder.")
    @click.option("--out", type=OUT_DIR, required=True, help="Model folder to write.")
    @click.option("--overwrite", is_flag=True, help="Replace an existing model there.")
    def snapshot_cmd(run_dir, out, overwrite):
        """Save the model of a run's latest checkpoint (usable mid-training; the run can still resume)."""
        from lumimvs.train.trainer import export_snapshot

        path = export_snapshot(run_dir, out, overwrite=overwrite)
        card = json.loads((path / "model.json").read_text())
        click.echo(f"wrote {path}: {card['steps']['total']} steps, held-out L_main {card['heldout_loss']['l_main']:.2f}")

    @cli.command("average-models")
    @click.argument("models", nargs=-1, required=True)
    @click.option("--weight", "weights", type=click.FloatRange(min=0), multiple=True,
                  help="One per model, in order (normalised to sum 1; default: equal).")
    @click.option("--out", type=OUT_DIR, required=True, help="Model folder to write.")
    @click.option("--batches", type=click.IntRange(min=0), default=200, show_default=True,
                  help="Held-out batches for the card's L_main (0: none).")
    @click.option("--overwrite", is_flag=True, help="Replace an existing model there.")
    def average_models_cmd(models, weights, out, batches, overwrite):
        """Average the weights of fine-tunes of one model that share its patterns (a model soup).

        MODELS are model folders, training run folders or 'default'. With the start model among them
        this interpolates a fine-tune back towards it (e.g. `default runs/ft --weight 0.5 --weight 0.5`)."""
        from lumimvs.train.averaging import write_average

        if len(models) < 2:
            raise click.UsageError("give two or more models to average")
        if weights and len(weights) != len(models):
            raise click.UsageError(f"{len(weights)} --weight for {len(models)} models: give one per model or none")
        loaded = [_load(m, None) for m in models]
        path = write_average([net for net, _ in loaded], list(weights) or [1.0] * len(models), list(models), out,
                             rig=loaded[0][1], heldout_batches=batches, overwrite=overwrite)
        card = json.loads(path.read_text())
        loss = card.get("heldout_loss")
        click.echo(f"wrote {path.parent}: mean of {len(models)} models"
                   + (f", held-out L_main {loss['l_main']:.2f} +- {loss['stderr']:.2f}" if loss else ""))

    @cli.command("patterns")
    @click.option("--model", "model_dir", default="default", show_default=True,
                  help="Model folder, a training run folder (its model/), or 'default' (the shipped model).")
    @click.option("--out", type=OUT_DIR, required=True, help="Folder for the pattern images.")
    @click.option("--rig", "rig_spec", metavar="PRESET|RIG.json", default=None,
                  help="Rig (default: the model's, if it is a preset or its rig.json exists).")
    @click.option("--overwrite", is_flag=True, help="Replace existing files.")
    def patterns_cmd(model_dir, out, rig_spec, overwrite):
        """Export a model's lighting patterns for capture (pos/neg 16-bit PNG + .npy, patterns.json)."""
        from lumimvs.model import export_patterns

        net, rig = _load(model_dir, rig_spec)
        if net.config.raw_mode:
            raise LumimvsError(f"{model_dir}: a raw-input model has no lighting patterns")
        if rig.leds.layout is None:
            raise LumimvsError(f"rig {rig.name!r} has explicit LED positions without a box layout; "
                               "cannot draw the pattern images")
        c = net.config
        ms = c.m_sensitive if c.has_sensitive else 0
        mi = c.m_insensitive if c.has_insensitive else 0
        extra = {
            "model": str(model_dir), "model_weights_sha256": net.card.get("weights_sha256"),
            "rig_name": rig.name, "rig_fingerprint": rig.fingerprint(),
            "branches": {"sensitive": list(range(ms)), "insensitive": list(range(ms, ms + mi))},
        }
        path = export_patterns(net.pattern_matrix().detach(), rig.leds.layout, out, overwrite=overwrite, extra=extra)
        click.echo(f"wrote {c.n_measurements} patterns ({2 * c.n_measurements} images) and {path}")
