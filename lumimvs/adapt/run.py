"""Rounds of adaptation, their records, and resume (``lumimvs reconstruct CAPTURE --out REC --adapt N``).

Layout::

    REC/...                          the unadapted reconstruction (what ``reconstruct`` writes without --adapt)
    REC/adapt/config.json            settings and what they adapt (written first; other inputs are refused)
    REC/adapt/round_N/finetune.ckpt  the fine-tune's checkpoint while it runs (removed once model/ is written)
    REC/adapt/round_N/model/         the adapted weights (save_model; the card's ``adaptation`` says from what)
    REC/adapt/round_N/features/ ...  the round's reconstruction: features of the adapted network, masks,
                                     mvs/, points.ply, reconstruct.json (as pipeline.run writes them)
    REC/adapt/round_N/round.json     the round's record (written last: the round is finished)
    REC/adapt/points.ply             the result: the points of the last round that improved
    REC/adapt/adapt.json             the summary (written last)

Every stage resumes: a killed fine-tune from its checkpoint (exactly), a killed reconstruction per
view, a finished round is skipped. Round N adapts the weights of round N - 1 (round 0: the base
model) on the confident points of round N - 1's reconstruction; a round that lowers the held-out
loss by less than ``min_improvement`` ends the adaptation and its weights are not used. A round is
kept only if its reconstruction has more confident points than the one it adapted to: the held-out
loss can fall while the stereo gets worse, and the count of points seen consistently by several
views needs no ground truth. It is not sufficient: a depth bias shared by every view passes it
(docs/results.md, "Self-supervised adaptation" and "A second independent scene"). With too few confident
points there is no adaptation: a warning, and the unadapted points stay the result.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lumimvs.adapt import pairs as P
from lumimvs.adapt.config import AdaptConfig
from lumimvs.adapt.finetune import PairSet, finetune
from lumimvs.adapt.method import NAME as ADAPTED_METHOD
from lumimvs.capture.format import load_capture
from lumimvs.errors import LumimvsError
from lumimvs.features.transform import ScreenedCapture, resolve_device
from lumimvs.io.files import atomic_path, check_output_dir, write_json_atomic
from lumimvs.io.provenance import capture_identity, check_rerun
from lumimvs.model.model_files import training_config
from lumimvs.model.network import load_model, read_model_card, resolve_model_dir, save_model
from lumimvs.mvs.geometry import cams_from_object

ADAPT_FORMAT = "lumimvs.adapt"


@dataclass
class AdaptResult:
    """What ``adapt`` produced."""

    points: Path
    """The result's point cloud: ``REC/adapt/points.ply``, or ``REC/points.ply`` when nothing was adapted."""
    rounds: list = field(default_factory=list)
    """The records (``round.json``) of the rounds, in order."""
    warnings: list = field(default_factory=list)
    """Lines for the user (too few confident points, ...)."""
    seconds: float = 0.0
    """Time this call spent on the adaptation (the base reconstruction excluded)."""


def confident_points(capture, src: Path, cfg: AdaptConfig) -> int:
    """How many fused points of the reconstruction in ``src`` are confident (``pairs.from_reconstruction``)."""
    return int(len(P.from_reconstruction(src, capture, cams_from_object(capture), cfg).xyz))


def _round_pairs(capture, src: Path, cfg: AdaptConfig, progress: bool):
    """``(train PairSet, held-out PairSet, counts)`` from the reconstruction in ``src``, or ``(None, None, counts)``."""
    cams = cams_from_object(capture)
    corr = P.from_reconstruction(src, capture, cams, cfg)
    counts = {"confident": int(len(corr.xyz))}
    corr = P.subsample(corr, cfg.max_points, cfg.seed)
    held = P.heldout_mask(corr.xyz, cfg.heldout_share, cfg.heldout_cell, cfg.seed)
    counts.update(train=int((~held).sum()), heldout=int(held.sum()))
    if counts["train"] < cfg.min_points or counts["heldout"] < max(cfg.min_points // 4, 2):
        return None, None, counts
    meas = P.gather_measurements(capture, corr, progress, blur=_features_blur(src))
    theta = np.array([capture.theta(v) for v in range(capture.num_views)])
    radius = cfg.neighbour_radius * corr.footprint
    sets = [PairSet.build(meas[m], corr.ok[m], theta, corr.xyz[m], radius[m]) for m in (~held, held)]
    return sets[0], sets[1], counts


def _features_blur(src: Path) -> float:
    """The measurement smoothing (px) the features of the reconstruction in ``src`` were made with."""
    doc = json.loads((src / "features" / "config.json").read_text())
    if "measurement_blur" in doc:  # what "auto" found
        return float(doc["measurement_blur"]["sigma"])
    given = doc.get("config", {}).get("measurement_blur", 0.0)
    return float(given) if isinstance(given, (int, float)) else 0.0


def round_cfg(recon_cfg, model_dir: Path):
    """The reconstruction settings of a round: the adapted model's features, the PatchMatch cost of learned features."""
    from lumimvs.pipeline import resolve_patchmatch

    features = dataclasses.replace(recon_cfg.features, method=ADAPTED_METHOD, model=str(model_dir))
    return dataclasses.replace(recon_cfg, features=features,
                               patchmatch=resolve_patchmatch(recon_cfg.patchmatch, recon_cfg.features.method))


def adapt(capture_dir, rec_dir, recon_cfg, cfg: AdaptConfig, overwrite: bool = False, progress: bool = True) -> AdaptResult:
    """Adapt the network of ``recon_cfg.features`` to the capture, reconstructing into ``rec_dir``
    (module docstring). The unadapted reconstruction is made (or resumed) first, by ``pipeline.run``."""
    from lumimvs.pipeline import features_identity
    from lumimvs.pipeline import run as reconstruct

    cfg.validate()
    if recon_cfg.features.method != "features":
        raise LumimvsError(f"--adapt: adapts the learned features (--method features), not --method {recon_cfg.features.method}")
    rec = check_output_dir(rec_dir)
    adir = rec / "adapt"
    if overwrite and adir.exists():
        shutil.rmtree(adir)
    reconstruct(recon_cfg, capture_dir, rec, overwrite=overwrite, progress=progress)
    t0 = time.perf_counter()
    capture = ScreenedCapture.of(load_capture(capture_dir))
    base_model = recon_cfg.features.model
    base_dir = resolve_model_dir(base_model)
    base_card = read_model_card(base_dir)
    made_from = features_identity(rec)
    settings = {**cfg.to_dict(), "reconstruct": {k: v for k, v in recon_cfg.to_dict().items() if k != "features"}}
    conf = adir / "config.json"
    if conf.exists():
        old = json.loads(conf.read_text())
        check_rerun(conf, old.get("made_from"), made_from, old.get("settings"), settings, ("rounds",))
    else:
        write_json_atomic(conf, {"format": ADAPT_FORMAT, "version": 1, "settings": settings, "made_from": made_from})
    device = resolve_device(recon_cfg.features.device)
    result = AdaptResult(points=rec / "points.ply")
    final, src, prev_model = None, rec, str(base_dir)
    for n in range(1, cfg.rounds + 1):
        rd = adir / f"round_{n}"
        prev_sha = read_model_card(resolve_model_dir(prev_model))["weights_sha256"]
        record_path = rd / "round.json"
        # the points' path is context (``identity_changes`` skips "path"): the folder may move
        round_from = {"path": str(src / "points.ply"), "model_sha256": prev_sha}
        if record_path.exists():
            record = json.loads(record_path.read_text())
            old_from = record.get("made_from")
            if old_from and "source_points" in old_from:  # written before the key was "path"
                old_from = {("path" if k == "source_points" else k): v for k, v in old_from.items()}
            check_rerun(record_path, old_from, round_from)
            result.rounds.append(record)
            if not record["adapted"]:
                result.warnings += record.get("warnings", [])
                break
            final, src, prev_model = rd, rd, str(rd / "model")
            continue
        times = {}
        t = time.perf_counter()
        model_dir = rd / "model"
        record = {"format": ADAPT_FORMAT + "-round", "version": 1, "round": n, "made_from": round_from}
        if not (model_dir / "model.json").exists():
            train, held, counts = _round_pairs(capture, src, cfg, progress)
            times["pairs_s"] = time.perf_counter() - t
            record["points"] = counts
            if train is None:
                msg = (f"warning: {src / 'points.ply'}: too few confident points to adapt ({counts['train']} for training, "
                       f"{counts['heldout']} held out; need {cfg.min_points} and {max(cfg.min_points // 4, 2)}, "
                       f"points seen consistently by >= {cfg.min_views} views); the "
                       f"{'unadapted' if n == 1 else f'round {n - 1}'} features are kept")
                record.update(adapted=False, reason="too few confident points", warnings=[msg], times=times)
                write_json_atomic(record_path, record)
                result.rounds.append(record)
                result.warnings.append(msg)
                break
            net = load_model(prev_model, rig=capture.rig)
            t = time.perf_counter()
            identity = {"round": n, "model_sha256": prev_sha, "settings": cfg.to_dict(), "points": counts,
                        "made_from": json.loads(json.dumps(made_from))}
            ckpt = rd / "finetune.ckpt"
            rd.mkdir(parents=True, exist_ok=True)
            ft = finetune(net, train, held, capture.rig, cfg, ckpt, identity, device, progress)
            times["finetune_s"] = time.perf_counter() - t
            improved = ft.heldout_best <= ft.heldout_before * (1 - cfg.min_improvement)
            record.update(heldout_loss={"before": ft.heldout_before, "best": ft.heldout_best, "history": ft.history},
                          best_step=ft.best_step, steps=ft.steps)
            if not improved:
                record.update(adapted=False, reason=f"the held-out loss did not improve by {cfg.min_improvement:.0%} "
                              f"({ft.heldout_before:.3f} -> {ft.heldout_best:.3f})", times=times)
                record["warnings"] = [f"note: adaptation round {n}: {record['reason']}; the "
                                      f"{'unadapted' if n == 1 else f'round {n - 1}'} features are kept"]
                write_json_atomic(record_path, record)
                ckpt.unlink(missing_ok=True)
                result.rounds.append(record)
                result.warnings += record["warnings"]
                break
            card = {k: base_card[k] for k in ("rig_fingerprint", "rig_name", "rig_spec") if k in base_card}
            if tc := training_config(base_card):
                card["train_config"] = tc
            card["adaptation"] = {
                "base_model": {"model": str(base_model or "default"), "weights_sha256": base_card["weights_sha256"]},
                "init_weights_sha256": prev_sha, "capture": capture_identity(capture), "round": n,
                "steps": ft.steps, "best_step": ft.best_step, "points": counts, "config": cfg.to_dict(),
                "heldout_loss": {"before": ft.heldout_before, "best": ft.heldout_best, "history": ft.history}}
            save_model(ft.net, model_dir, card, overwrite=True)
            ckpt.unlink(missing_ok=True)
        else:
            card = read_model_card(model_dir)["adaptation"]
            record.update(points=card["points"], heldout_loss=card["heldout_loss"], best_step=card["best_step"],
                          steps=card["steps"])
        t = time.perf_counter()
        reconstruct(round_cfg(recon_cfg, model_dir), capture_dir, rd, progress=progress)
        times["reconstruct_s"] = time.perf_counter() - t
        after, before = confident_points(capture, rd, cfg), record["points"]["confident"]
        record.update(adapted=after > before, model_sha256=read_model_card(model_dir)["weights_sha256"], times=times,
                      points_ply=str(rd / "points.ply"), confident_after=after)
        if after <= before:
            record["reason"] = (f"its reconstruction has no more confident points than the one it adapted to "
                                f"({after} against {before})")
            record["warnings"] = [f"note: adaptation round {n}: {record['reason']}; the "
                                  f"{'unadapted' if n == 1 else f'round {n - 1}'} features are kept"]
            result.warnings += record["warnings"]
        write_json_atomic(record_path, record)
        result.rounds.append(record)
        if after <= before:
            break
        final, src, prev_model = rd, rd, str(model_dir)
    if final is not None:
        data = (final / "points.ply").read_bytes()
        with atomic_path(adir / "points.ply") as tmp:
            tmp.write_bytes(data)
        result.points = adir / "points.ply"
    else:
        (adir / "points.ply").unlink(missing_ok=True)
    result.seconds = time.perf_counter() - t0
    write_json_atomic(adir / "adapt.json", {
        "format": ADAPT_FORMAT, "version": 1, "points": str(result.points),
        "final_round": None if final is None else int(final.name.split("_")[1]),
        "rounds": [{k: r.get(k) for k in ("round", "adapted", "reason", "points", "heldout_loss", "best_step", "steps",
                                          "confident_after", "times")} for r in result.rounds],
        "warnings": result.warnings, "made_from": made_from})
    return result
