"""``lumimvs train``, ``lumimvs evaluate-model`` and ``lumimvs patterns``."""

from __future__ import annotations

import json
from pathlib import Path

import click

from lumimvs.cli_types import NON_NEGATIVE, OUT_DIR, POSITIVE, finite
from lumimvs.errors import LumimvsError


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


_NOISE_FIELDS = (("full_well", "--full-well"), ("read_noise", "--read-noise"), ("headroom", "--headroom"),
                 ("relative_sigma", "--relative-noise"), ("gain_sigma", "--gain-noise"),
                 ("outlier_share", "--outlier-share"), ("outlier_kind", "--outlier-kind"),
                 ("outlier_scale", "--outlier-scale"))


def _noise_options(f):
    """The physical-noise options shared by ``train`` and ``evaluate-model``."""
    opts = [
        click.option("--noise", "noise_kind", type=click.Choice(["multiplicative", "physical"]), default=None,
                     help="Measurement noise: 'multiplicative' (train: N(1, 1 %) on the measurements, the paper's; "
                          "evaluate-model: none) or 'physical' (noisy pos/neg photos rebuilt; lumimvs.model.sensor_noise)."),
        click.option("--full-well", type=finite(0, min_open=True), default=None, metavar="E",
                     help="Physical noise: electrons at full scale (shot noise; default 20000)."),
        click.option("--read-noise", type=finite(0), default=None, metavar="E",
                     help="Physical noise: read noise, electrons (default 3)."),
        click.option("--headroom", type=finite(1), default=None,
                     help="Physical noise: a photo's full scale is this times its brightest value in the batch (default 1.25)."),
        click.option("--relative-noise", type=finite(0), default=None, metavar="SIGMA",
                     help="Physical noise: per-pixel noise proportional to the value, e.g. 0.1 for a path tracer's (default 0)."),
        click.option("--gain-noise", type=finite(0), default=None, metavar="SIGMA",
                     help="Physical noise: per-photo gain error N(1, SIGMA) (default 0)."),
        click.option("--outlier-share", type=finite(0, 1), default=None,
                     help="Physical noise: share of outlier pixels (default 0)."),
        click.option("--outlier-kind", type=click.Choice(["student_t", "salt"]), default=None,
                     help="Physical noise: Student-t outliers (default) or salt (the pixel reads full scale)."),
        click.option("--outlier-scale", type=finite(0), default=None,
                     help="Physical noise: scale of the Student-t outliers, of full scale (default 0.05)."),
    ]
    for opt in reversed(opts):
        f = opt(f)
    return f


def _sensor_noise(noise_kind, base, values):
    """The ``SensorNoiseConfig`` the options ask for (``None``: multiplicative), starting from ``base``
    (a run's saved one, or ``None``); a physical-noise option without physical noise is a usage error."""
    from lumimvs.model.sensor_noise import SensorNoiseConfig

    given = {fld: values[fld] for fld, _ in _NOISE_FIELDS if values.get(fld) is not None}
    physical = noise_kind == "physical" or (noise_kind is None and base is not None)
    if not physical:
        if given:
            flag = dict(_NOISE_FIELDS)[sorted(given)[0]]
            raise click.UsageError(f"{flag} needs --noise physical")
        return None
    d = {**(base.to_dict() if base is not None else {}), **given}
    try:
        return SensorNoiseConfig.from_dict(d, "--noise physical")
    except LumimvsError as e:
        raise click.UsageError(str(e)) from None


def _randomisation_options(f):
    """The domain-randomisation options of the sampler shared by ``train`` and ``evaluate-model``."""
    opts = [
        click.option("--led-gain", "led_gain_sigma", type=finite(0), default=None, metavar="SIGMA",
                     help="LED calibration error: per-LED factors N(1, SIGMA) per batch (default 0, the paper's generator)."),
        click.option("--view-gain", "view_gain_sigma", type=finite(0), default=None, metavar="SIGMA",
                     help="Camera gain error per view, N(1, SIGMA) (default 0)."),
        click.option("--interreflection", type=finite(0, 1), default=None,
                     help="Share of points given a smooth interreflection term (default 0)."),
        click.option("--interreflection-strength", type=finite(0), default=None,
                     help="Largest strength of that term, relative to the lumitexel's mean (default 0.3)."),
    ]
    for opt in reversed(opts):
        f = opt(f)
    return f


def register(cli: click.Group) -> None:
    """Add the training-stage commands to the ``lumimvs`` group."""

    @cli.command("train")
    @click.option("--rig", "rig_spec", metavar="PRESET|RIG.json", default=None,
                  help="Rig to train for (required for a new run; taken from the run with --resume).")
    @click.option("--out", type=OUT_DIR, required=True, help="Run folder.")
    @click.option("--steps", type=click.IntRange(min=1), default=None,
                  help="Total steps, split 1:1:3 over the phases like the paper's 100K+100K+300K "
                       "(a single-branch model: all joint). Default: the paper's 500K.")
    @click.option("--steps-sensitive", type=click.IntRange(min=0), default=None, help="Steps of phase 1 (overrides --steps).")
    @click.option("--steps-insensitive", type=click.IntRange(min=0), default=None, help="Steps of phase 2 (overrides --steps).")
    @click.option("--steps-joint", type=click.IntRange(min=0), default=None, help="Steps of phase 3 (overrides --steps).")
    @click.option("--k", type=click.IntRange(min=2), default=None, help="Point pairs per batch (default 25).")
    @click.option("--lr", type=POSITIVE, default=None, help="Adam learning rate (default 1e-4).")
    @click.option("--lam", type=NON_NEGATIVE, default=None, help="Weight of the combine-layer regulariser (default 3).")
    @click.option("--m-sensitive", type=click.IntRange(min=0), default=None, help="Measurements of the sensitive branch (default 3).")
    @click.option("--m-insensitive", type=click.IntRange(min=0), default=None, help="Measurements of the insensitive branch (default 5).")
    @click.option("--branch", type=click.Choice(["both", "sensitive", "insensitive"]), default=None,
                  help="Train a single-branch model (Table-1 ablation); default both.")
    @click.option("--occlusion", type=finite(0, 1), default=None,
                  help="Share of training points self-shadowed by a random occluder (default 0, the paper's generator).")
    @click.option("--metal-share", type=finite(0, 1), default=None,
                  help="Share of training points given a dark, shiny, anisotropic (brushed-metal) material (default 0, the paper's generator).")
    @click.option("--max-pair-angle", type=finite(0, 180, min_open=True), default=None, metavar="DEG",
                  help="Largest turntable angle between the two views of a training pair (default: any, the paper's generator).")
    @click.option("--cluster-size", type=click.IntRange(min=1), default=None,
                  help="Training points per cluster of neighbours (same material and views; default 1, the paper's generator).")
    @click.option("--cluster-radius", type=finite(0, min_open=True), default=None, metavar="MM",
                  help="Largest distance of a cluster's neighbours from its anchor (default 3 mm).")
    @_noise_options
    @_randomisation_options
    @click.option("--init", "init_model", metavar="MODEL", default=None,
                  help="Fine-tune: start from this model folder (or 'default'); --steps then all go to the joint phase.")
    @click.option("--freeze-patterns", is_flag=True, default=None,
                  help="Keep the pattern layers fixed (train only the networks after them), so captures "
                       "photographed with --init's patterns stay valid for the new model.")
    @click.option("--seed", type=click.IntRange(min=0), default=None, help="Seed (default 0).")
    @click.option("--device", default=None, help="auto (default), cpu or cuda[:N].")
    @click.option("--threads", type=click.IntRange(min=1), default=None, help="torch threads (default: PyTorch's).")
    @click.option("--checkpoint-every", type=click.IntRange(min=1), default=None, help="Steps between checkpoints (default 1000).")
    @click.option("--log-every", type=click.IntRange(min=1), default=None, help="Steps between log records (default 100).")
    @click.option("--eval-batches", type=click.IntRange(min=2), default=None, help="Held-out batches for the final model's card (default 200).")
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
    def train(rig_spec, out, steps, steps_sensitive, steps_insensitive, steps_joint, k, lr, lam, m_sensitive,
              m_insensitive, branch, occlusion, metal_share, max_pair_angle, cluster_size, cluster_radius, noise_kind,
              full_well, read_noise, headroom, relative_noise, gain_noise, outlier_share, outlier_kind, outlier_scale,
              led_gain_sigma, view_gain_sigma, interreflection, interreflection_strength, init_model, freeze_patterns, seed, device, threads, checkpoint_every, log_every, eval_batches, resume, overwrite,
              stop_at, ddp, quiet):
        """Train the photometric feature transform for a rig (pre-train each branch, then jointly).

        Writes RUN/config.json, RUN/log.jsonl, RUN/checkpoints/last.pt and, at the end, the model
        RUN/model (with its held-out L_main). Ctrl-C stops after the current step and saves a
        checkpoint; continue with --resume. Data-parallel: torchrun --nproc-per-node N -m lumimvs.train
        (the same options; --ddp implied).
        """
        from lumimvs.train.distributed import SINGLE, init_from_env
        from lumimvs.train.trainer import TrainConfig, read_run_config, run, split_steps

        if resume and overwrite:
            raise click.UsageError("give either --resume or --overwrite, not both")
        if resume:
            base = read_run_config(out)
        else:
            if rig_spec is None:
                raise click.UsageError("--rig is required for a new run")
            base = TrainConfig(rig=rig_spec)
        d = base.to_dict()
        net = dict(d["network"] or {})
        for key, val in (("m_sensitive", m_sensitive), ("m_insensitive", m_insensitive), ("branch", branch)):
            if val is not None:
                net[key] = val
        if not resume and branch in ("sensitive", "insensitive"):
            net.setdefault("m_insensitive" if branch == "sensitive" else "m_sensitive", 0)
        d["network"] = net or None
        if init_model is not None:
            d["init"] = init_model
        if steps is not None:
            d.update(split_steps(steps, net.get("branch", "both")) if d.get("init") is None
                     else {"steps_sensitive": 0, "steps_insensitive": 0, "steps_joint": steps})
        for key, val in (("steps_sensitive", steps_sensitive), ("steps_insensitive", steps_insensitive),
                         ("steps_joint", steps_joint), ("k", k), ("lr", lr), ("lam", lam), ("occlusion", occlusion),
                         ("metal_share", metal_share), ("max_pair_angle", max_pair_angle),
                         ("cluster_size", cluster_size), ("cluster_radius", cluster_radius),
                         ("led_gain_sigma", led_gain_sigma), ("view_gain_sigma", view_gain_sigma),
                         ("interreflection", interreflection), ("interreflection_strength", interreflection_strength),
                         ("freeze_patterns", freeze_patterns), ("seed", seed),
                         ("device", device), ("threads", threads), ("checkpoint_every", checkpoint_every),
                         ("log_every", log_every), ("eval_batches", eval_batches)):
            if val is not None:
                d[key] = val
        if rig_spec is not None:
            d["rig"] = rig_spec
        noise = _sensor_noise(noise_kind, base.sensor_noise, dict(
            full_well=full_well, read_noise=read_noise, headroom=headroom, relative_sigma=relative_noise,
            gain_sigma=gain_noise, outlier_share=outlier_share, outlier_kind=outlier_kind, outlier_scale=outlier_scale))
        d["sensor_noise"] = None if noise is None else noise.to_dict()
        cfg = TrainConfig.from_dict(d)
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
    @click.option("--occlusion", type=finite(0, 1), default=0.0, show_default=True,
                  help="Share of held-out points self-shadowed by a random occluder (0: the paper's measure).")
    @click.option("--metal-share", type=finite(0, 1), default=0.0, show_default=True,
                  help="Share of held-out points with a brushed-metal material (0: the paper's measure).")
    @click.option("--max-pair-angle", type=finite(0, 180, min_open=True), default=None, metavar="DEG",
                  help="Largest turntable angle between the two views of a held-out pair (default: any, the paper's measure).")
    @click.option("--cluster-size", type=click.IntRange(min=1), default=1, show_default=True,
                  help="Held-out points per cluster of neighbours (1: the paper's measure; 25 / c clusters per batch).")
    @click.option("--cluster-radius", type=finite(0, min_open=True), default=3.0, show_default=True, metavar="MM",
                  help="Largest distance of a cluster's neighbours from its anchor.")
    @_noise_options
    @_randomisation_options
    @click.option("--json", "as_json", is_flag=True, help="Print the result as JSON (the last line).")
    def evaluate_model_cmd(model_dir, rig_spec, batches, k, branch, device, occlusion, metal_share, max_pair_angle,
                           cluster_size, cluster_radius, noise_kind, full_well, read_noise, headroom, relative_noise,
                           gain_noise, outlier_share, outlier_kind, outlier_scale, led_gain_sigma, view_gain_sigma,
                           interreflection, interreflection_strength, as_json):
        """Held-out L_main of a model (the paper's Table 1; uninformative features: about 80.5 at k = 25)."""
        from lumimvs.render.sampling import SamplingConfig
        from lumimvs.train.evaluate import evaluate_model
        from lumimvs.train.trainer import resolve_device

        noise = _sensor_noise(noise_kind, None, dict(
            full_well=full_well, read_noise=read_noise, headroom=headroom, relative_sigma=relative_noise,
            gain_sigma=gain_noise, outlier_share=outlier_share, outlier_kind=outlier_kind, outlier_scale=outlier_scale))
        randomisation = {key: val for key, val in (
            ("led_gain_sigma", led_gain_sigma), ("view_gain_sigma", view_gain_sigma), ("interreflection", interreflection),
            ("interreflection_strength", interreflection_strength)) if val is not None}
        net, rig = _load(model_dir, rig_spec)
        dev = resolve_device(device)
        try:
            res = evaluate_model(net.to(dev), rig, n_batches=batches, k=k, branch=branch, device=dev,
                                 sampling=SamplingConfig(occlusion=occlusion, metal_share=metal_share,
                                                         max_pair_angle=max_pair_angle, cluster_size=cluster_size,
                                                         cluster_radius=cluster_radius, **randomisation),
                                 sensor_noise=noise)
        except ValueError as e:
            raise LumimvsError(f"{model_dir}: {e}") from None
        res["model"] = str(model_dir)
        res.update(occlusion=occlusion, metal_share=metal_share, max_pair_angle=max_pair_angle,
                   cluster_size=cluster_size, cluster_radius=cluster_radius, **randomisation)
        if as_json:
            click.echo(json.dumps(res))
        else:
            click.echo(f"L_main = {res['l_main']:.2f} +- {res['stderr']:.2f} (k = {k}, {batches} batches, "
                       f"branch {res['branch']}, rig {rig.name}, occlusion {occlusion:g}, metal share {metal_share:g}"
                       + (f", pairs within {max_pair_angle:g} deg" if max_pair_angle is not None else "")
                       + (f", clusters of {cluster_size} within {cluster_radius:g} mm" if cluster_size > 1 else "")
                       + (f", physical noise {noise.to_dict()}" if noise is not None else "")
                       + "".join(f", {key} {val:g}" for key, val in randomisation.items()) + ")")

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
