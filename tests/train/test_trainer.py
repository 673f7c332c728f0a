"""The trainer: phases, exact resume, checkpoints, run-folder rules, and that training learns."""

from __future__ import annotations

import json
import os
import signal

import pytest
import torch

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.files import OutputExistsError
from lumimvs.model import load_model
from lumimvs.train import trainer as tr
from lumimvs.train.finetune import load_init
from lumimvs.train.tasks import lightstage
from lumimvs.train.trainer import (
    CheckpointError,
    ConfigMismatchError,
    TrainConfig,
    load_checkpoint,
    run,
    split_steps,
)

LITE = "lightstage-lite"


def small_cfg(**kw) -> TrainConfig:
    """A quick run on the lite rig: 4 + 4 + 8 steps, checkpoints every 3 steps, a log record per step."""
    base = {"rig": LITE, "steps_sensitive": 4, "steps_insensitive": 4, "steps_joint": 8, "checkpoint_every": 3,
            "log_every": 1, "eval_batches": 2, "threads": 2, "device": "cpu"}
    base.update(kw)
    return TrainConfig(**base)


def weights(run_dir):
    return torch.load(run_dir / "model" / "model.pt", weights_only=True)


def log_losses(run_dir):
    return [(r["step"], r["phase"], r["loss"]) for r in map(json.loads, (run_dir / "log.jsonl").read_text().splitlines())]


def assert_same_weights(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted small run."""
    out = tmp_path_factory.mktemp("ref") / "run"
    run(small_cfg(), out, progress=False)
    return out


def test_run_folder_contents(reference):
    doc = json.loads((reference / "config.json").read_text())
    assert doc["format"] == "lumimvs.train-config" and doc["rig_name"] == LITE
    cfg = doc["config"]
    assert cfg["network"]["n_leds"] == 1536 and cfg["network"]["noise_sigma"] == 0.01
    assert (cfg["steps_sensitive"], cfg["steps_insensitive"], cfg["steps_joint"]) == (4, 4, 8)
    recs = [json.loads(l) for l in (reference / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs] == list(range(1, 17))
    assert [r["phase"] for r in recs] == ["sensitive"] * 4 + ["insensitive"] * 4 + ["joint"] * 8
    for r in recs:
        assert set(r) >= {"step", "phase", "loss", "l_main", "steps_per_s"}
    # the joint loss includes lam * ||W_combine|| (identity init: 3 * 4 = 12 above L_main)
    assert recs[8]["loss"] - recs[8]["l_main"] == pytest.approx(12.0, abs=0.1)
    assert recs[0]["loss"] == recs[0]["l_main"]
    ck = load_checkpoint(reference / "checkpoints" / "last.pt")
    assert ck["step"] == 16 and ck["phase"] == "joint" and ck["optimizer"] is not None
    net = load_model(reference / "model")
    card = net.card
    assert card["rig_name"] == LITE and card["rig_fingerprint"]
    assert card["steps"] == {"sensitive": 4, "insensitive": 4, "joint": 8, "total": 16}
    assert set(card["heldout_loss"]) >= {"l_main", "stderr", "k", "batches"} and card["heldout_loss"]["k"] == 25
    assert card["train_config"] == cfg and card["trained"]


def test_pretraining_phases_touch_only_their_branch(tmp_path):
    out = tmp_path / "run"
    run(small_cfg(steps_insensitive=0, steps_joint=0, checkpoint_every=100), out, progress=False)
    trained = load_model(out / "model")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        init = tr.FeatureNet(trained.config)
    a, b = init.state_dict(), trained.state_dict()
    for k in a:
        changed = not torch.equal(a[k], b[k])
        assert changed == k.startswith("sensitive_"), k


@pytest.mark.parametrize("stop", [6, 4])  # inside phase 2 (with Adam state) and exactly at a phase boundary
def test_resume_is_exact(tmp_path, reference, stop):
    out = tmp_path / "run"
    run(small_cfg(), out, progress=False, stop_at=stop)
    assert not (out / "model").exists()
    assert load_checkpoint(out / "checkpoints" / "last.pt")["step"] == stop
    # appended log records past the checkpoint (a crash after the last checkpoint) are dropped on resume
    with open(out / "log.jsonl", "a") as f:
        f.write(json.dumps({"step": stop + 1, "phase": "x", "loss": 0.0}) + "\n")
    run(small_cfg(checkpoint_every=5), out, resume=True, progress=False)  # runtime fields may differ
    assert_same_weights(weights(out), weights(reference))
    assert log_losses(out) == log_losses(reference)


def test_ctrl_c_saves_a_checkpoint_and_resume_is_exact(tmp_path, reference, monkeypatch):
    out = tmp_path / "run"
    real = lightstage.sample_training_batch
    calls = {"n": 0}

    def sample_and_interrupt(*a, **kw):
        calls["n"] += 1
        if calls["n"] == 10:  # Ctrl-C during step 10: the step is finished, then the run stops
            os.kill(os.getpid(), signal.SIGINT)
        return real(*a, **kw)

    monkeypatch.setattr(lightstage, "sample_training_batch", sample_and_interrupt)
    before = signal.getsignal(signal.SIGINT)  # default_int_handler, or SIG_IGN in a background job
    with pytest.raises(KeyboardInterrupt):
        run(small_cfg(checkpoint_every=100), out, progress=False)
    monkeypatch.setattr(lightstage, "sample_training_batch", real)
    assert load_checkpoint(out / "checkpoints" / "last.pt")["step"] == 10
    assert signal.getsignal(signal.SIGINT) is before  # handler restored
    run(small_cfg(checkpoint_every=100), out, resume=True, progress=False)
    assert_same_weights(weights(out), weights(reference))


def test_existing_run_needs_resume_or_overwrite(tmp_path):
    out = tmp_path / "run"
    cfg = small_cfg(steps_sensitive=1, steps_insensitive=1, steps_joint=1)
    run(cfg, out, progress=False)
    with pytest.raises(OutputExistsError, match="--resume"):
        run(cfg, out, progress=False)
    run(cfg, out, overwrite=True, progress=False)
    assert len(log_losses(out)) == 3
    with pytest.raises(LumimvsError):
        run(cfg, out, resume=True, overwrite=True, progress=False)
    run(cfg, out, resume=True, progress=False)  # a finished run: nothing to do, the model is rewritten
    assert len(log_losses(out)) == 3


def test_resume_refuses_another_config(tmp_path):
    out = tmp_path / "run"
    run(small_cfg(), out, progress=False, stop_at=2)
    with pytest.raises(ConfigMismatchError, match="lr"):
        run(small_cfg(lr=1e-3), out, resume=True, progress=False)
    with pytest.raises(ConfigMismatchError, match="steps_joint"):
        run(small_cfg(steps_joint=9), out, resume=True, progress=False)


def test_resume_without_a_run(tmp_path):
    with pytest.raises(FormatError, match="config.json"):
        run(small_cfg(), tmp_path / "nothing", resume=True, progress=False)


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "empty"])
def test_damaged_checkpoint_is_a_clear_error(tmp_path, damage):
    out = tmp_path / "run"
    run(small_cfg(), out, progress=False, stop_at=3)
    ck = out / "checkpoints" / "last.pt"
    data = ck.read_bytes()
    if damage == "truncate":
        ck.write_bytes(data[: len(data) // 2])
    elif damage == "flip":
        i = len(data) - 1000
        ck.write_bytes(data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:])
    elif damage == "garbage":
        ck.write_bytes(b"not a checkpoint at all" * 10)
    else:
        ck.write_bytes(b"")
    with pytest.raises(CheckpointError) as e:
        run(small_cfg(), out, resume=True, progress=False)
    assert str(ck) in str(e.value)


def test_config_validation_and_resolution():
    from lumimvs.rig import get_preset

    rig = get_preset(LITE)
    with pytest.raises(FormatError, match="lr"):
        TrainConfig(rig=LITE, lr=0).resolved(rig)
    with pytest.raises(FormatError, match="k"):
        TrainConfig(rig=LITE, k=1).resolved(rig)
    with pytest.raises(FormatError, match="device"):
        TrainConfig(rig=LITE, device="tpu").resolved(rig)
    with pytest.raises(FormatError, match="n_leds"):
        TrainConfig(rig=LITE, network={"n_leds": 10}).resolved(rig)
    with pytest.raises(FormatError, match="raw_inputs"):
        TrainConfig(rig=LITE, network={"raw_inputs": 96}).resolved(rig)
    with pytest.raises(FormatError, match="network.m_sensitive"):
        TrainConfig(rig=LITE, network={"m_sensitive": -1}).resolved(rig)
    for bad_angle in (0, -5, 200, True):
        with pytest.raises(FormatError, match="max_pair_angle"):
            TrainConfig(rig=LITE, max_pair_angle=bad_angle).resolved(rig)
    for bad_size in (0, 26, 2.5):
        with pytest.raises(FormatError, match="cluster_size"):
            TrainConfig(rig=LITE, cluster_size=bad_size).resolved(rig)
    with pytest.raises(FormatError, match="cluster_radius"):
        TrainConfig(rig=LITE, cluster_radius=0).resolved(rig)
    with pytest.raises(FormatError, match="bogus"):
        TrainConfig.from_dict({"bogus": 1})
    single = TrainConfig(rig=LITE, network={"branch": "insensitive"}).resolved(rig)
    assert single.network.m_sensitive == 0 and single.steps_sensitive == single.steps_insensitive == 0
    cfg = TrainConfig(rig=LITE, network={"m_sensitive": 5, "m_insensitive": 3}).resolved(rig)
    back = TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back.to_dict() == cfg.to_dict()
    assert split_steps(500_000) == {"steps_sensitive": 100_000, "steps_insensitive": 100_000, "steps_joint": 300_000}
    assert split_steps(7, "sensitive") == {"steps_sensitive": 0, "steps_insensitive": 0, "steps_joint": 7}
    assert sum(split_steps(7).values()) == 7
    d = TrainConfig()
    assert (d.k, d.lr, d.lam, d.noise_sigma) == (25, 1e-4, 3.0, 0.01)
    assert d.total_steps == 500_000


def test_single_branch_model_trains(tmp_path):
    out = tmp_path / "run"
    run(small_cfg(network={"branch": "sensitive"}, steps_joint=3), out, progress=False)
    net = load_model(out / "model")
    assert net.config.branch == "sensitive" and net.card["steps"]["total"] == 3


@pytest.mark.slow
def test_short_training_learns(tmp_path):
    """A few hundred steps on lightstage-lite bring the held-out L_main clearly below random (~78-80.5).

    Measured (lr 1e-3, 80 + 80 + 240 steps): 42.7 +- 0.26 on 200 held-out batches; random init 78.4.
    """
    out = tmp_path / "run"
    cfg = small_cfg(lr=1e-3, checkpoint_every=10_000, log_every=50, eval_batches=100, **split_steps(400))
    run(cfg, out, progress=False)
    h = load_model(out / "model").card["heldout_loss"]
    assert h["l_main"] < 55.0, h
    assert h["stderr"] < 0.5


def test_snapshot_of_an_unfinished_run(tmp_path):
    from lumimvs.model import load_model, read_model_card
    from lumimvs.train.trainer import TrainConfig, export_snapshot, load_checkpoint, run

    cfg = TrainConfig(rig="lightstage-lite", steps_sensitive=4, steps_insensitive=4, steps_joint=8, eval_batches=4,
                      network={"sensitive_widths": [16, 16], "insensitive_pre_widths": [16, 8],
                               "insensitive_post_widths": [16]}, checkpoint_every=100, threads=1)
    run(cfg, tmp_path / "run", progress=False, stop_at=10)
    assert not (tmp_path / "run" / "model").exists()
    out = export_snapshot(tmp_path / "run", tmp_path / "snap")
    card = read_model_card(out)
    assert card["steps"] == {"sensitive": 4, "insensitive": 4, "joint": 2, "total": 10}
    assert card["snapshot_of"]["planned_steps"]["total"] == 16
    net = load_model(out)
    ckpt = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    for k, v in net.state_dict().items():
        assert (v == ckpt["model"][k]).all()
    run(cfg, tmp_path / "run", resume=True, progress=False)   # the run continues untouched
    assert (tmp_path / "run" / "model" / "model.json").exists()


def test_fine_tuning_starts_from_the_init_model(tmp_path, reference):
    base = reference / "model"
    cfg = small_cfg(init=str(base), steps_sensitive=0, steps_insensitive=0, steps_joint=0, occlusion=0.5)
    run(cfg, tmp_path / "zero", progress=False)  # no steps: the init's weights, evaluated and carded
    assert_same_weights(weights(tmp_path / "zero"), weights(reference))
    card = load_model(tmp_path / "zero" / "model").card
    assert card["init_model"]["weights_sha256"] == load_model(base).card["weights_sha256"]
    assert card["init_model"]["steps"]["total"] == 16 and card["train_config"]["occlusion"] == 0.5
    assert card["steps"] == {"sensitive": 0, "insensitive": 0, "joint": 0, "total": 0, "total_with_init": 16}

    run(small_cfg(init=str(base), steps_sensitive=0, steps_insensitive=0, steps_joint=3, occlusion=0.5),
        tmp_path / "ft", progress=False)
    tuned = weights(tmp_path / "ft")
    assert any(not torch.equal(tuned[k], weights(reference)[k]) for k in tuned)
    # a fine-tune of the fine-tune counts every step since the random initialisation
    run(small_cfg(init=str(tmp_path / "ft" / "model"), steps_sensitive=0, steps_insensitive=0, steps_joint=2),
        tmp_path / "ft2", progress=False)
    assert load_model(tmp_path / "ft2" / "model").card["steps"]["total_with_init"] == 16 + 3 + 2

    other = small_cfg(init=str(base), network={"m_sensitive": 2})
    with pytest.raises(FormatError, match="m_sensitive"):
        run(other, tmp_path / "bad", progress=False)
    assert not (tmp_path / "bad").exists()  # refused before anything is written


def test_fine_tuning_refuses_a_replaced_init_model(tmp_path, reference):
    import shutil

    base = tmp_path / "base"
    shutil.copytree(reference / "model", base)
    cfg = small_cfg(init=str(base), steps_sensitive=0, steps_insensitive=0, steps_joint=4)
    run(cfg, tmp_path / "ft", progress=False, stop_at=0)  # started, no checkpoint yet
    (tmp_path / "ft" / "checkpoints" / "last.pt").unlink()
    record = json.loads((tmp_path / "ft" / "config.json").read_text())["init_model"]
    shutil.rmtree(base)
    run(small_cfg(steps_joint=5), tmp_path / "other", progress=False)
    shutil.copytree(tmp_path / "other" / "model", base)
    # resuming without a checkpoint is refused (issue 17, defect 5) before the init model is read ...
    with pytest.raises(CheckpointError, match=r"last\.pt"):
        run(cfg, tmp_path / "ft", resume=True, progress=False)
    # ... and the init loader itself refuses weights other than the recorded ones
    net = tr.FeatureNet(load_model(base).config)
    with pytest.raises(FormatError, match="weights_sha256"):
        load_init(net, cfg.init, record)


def test_runs_saved_before_occlusion_existed_still_resume(tmp_path):
    out = tmp_path / "run"
    run(small_cfg(), out, progress=False, stop_at=3)
    doc = json.loads((out / "config.json").read_text())
    for key in ("occlusion", "init", "metal_share", "max_pair_angle", "cluster_size", "cluster_radius"):
        del doc["config"][key]
    (out / "config.json").write_text(json.dumps(doc))
    run(small_cfg(), out, resume=True, progress=False)
    assert (out / "model" / "model.json").exists()
    with pytest.raises(ConfigMismatchError, match="occlusion"):
        run(small_cfg(occlusion=0.5), out, resume=True, progress=False)
    with pytest.raises(ConfigMismatchError, match="max_pair_angle"):
        run(small_cfg(max_pair_angle=45), out, resume=True, progress=False)


PHYSICAL = {"full_well": 2000.0, "read_noise": 3.0, "relative_sigma": 0.05, "gain_sigma": 0.02, "outlier_share": 0.01}


def test_physical_noise_trains_resumes_exactly_and_is_recorded(tmp_path, reference):
    ref = tmp_path / "ref"
    run(small_cfg(sensor_noise=PHYSICAL), ref, progress=False)
    out = tmp_path / "run"
    run(small_cfg(sensor_noise=PHYSICAL), out, progress=False, stop_at=6)
    run(small_cfg(sensor_noise=PHYSICAL, checkpoint_every=5), out, resume=True, progress=False)
    assert_same_weights(weights(out), weights(ref))
    assert log_losses(out) == log_losses(ref)
    # another noise than the default run's: other weights
    a, b = weights(ref), weights(reference)
    assert not all(torch.equal(a[k], b[k]) for k in a)
    cfg = json.loads((ref / "config.json").read_text())["config"]
    assert cfg["sensor_noise"]["full_well"] == 2000.0 and cfg["network"]["sensor_noise"] == cfg["sensor_noise"]
    net = load_model(ref / "model")
    assert net.config.sensor_noise.relative_sigma == 0.05 and net.card["train_config"]["sensor_noise"]["gain_sigma"] == 0.02
    with pytest.raises(ConfigMismatchError, match="sensor_noise"):
        run(small_cfg(), out, resume=True, progress=False)
    with pytest.raises(FormatError, match="sensor_noise.full_well"):
        TrainConfig(sensor_noise={"full_well": 0})


def test_default_run_config_has_no_sensor_noise(reference):
    cfg = json.loads((reference / "config.json").read_text())["config"]
    assert cfg["sensor_noise"] is None and "sensor_noise" not in cfg["network"]


def test_fine_tune_with_physical_noise_from_a_multiplicative_model(tmp_path, reference):
    out = tmp_path / "ft"
    run(small_cfg(init=str(reference / "model"), steps_sensitive=0, steps_insensitive=0, steps_joint=2,
                  sensor_noise=PHYSICAL), out, progress=False)
    assert load_model(out / "model").config.sensor_noise is not None


def test_resume_with_a_missing_checkpoint_is_a_clear_error(tmp_path):
    """Issue 17, defect 5: it used to restart from step 0 and rewrite the log."""
    out = tmp_path / "run"
    run(small_cfg(), out, progress=False, stop_at=3)
    (out / "checkpoints" / "last.pt").unlink()
    log = (out / "log.jsonl").read_text()
    with pytest.raises(CheckpointError, match=r"last\.pt.*no such file"):
        run(small_cfg(), out, resume=True, progress=False)
    assert (out / "log.jsonl").read_text() == log and not (out / "checkpoints" / "last.pt").exists()


def test_randomisation_fields_are_validated_by_name():
    for fld, val in (("led_gain_sigma", -0.1), ("view_gain_sigma", float("inf")), ("interreflection", 1.5),
                     ("interreflection_strength", -1.0), ("conductor_share", 1.5), ("exact_dielectric_share", -0.1),
                     ("conductor_fresnel", "spectral")):
        with pytest.raises(FormatError, match=fld):
            TrainConfig(**{fld: val}).validate()


def test_fresnel_fields_reach_the_training_distribution():
    from lumimvs.train.tasks.lightstage import sampling_config

    s = sampling_config(TrainConfig(conductor_share=0.3, conductor_fresnel="schlick", exact_dielectric_share=0.2))
    assert (s.conductor_share, s.conductor_fresnel, s.exact_dielectric_share) == (0.3, "schlick", 0.2)


def test_frozen_patterns_stay_bit_identical_and_the_rest_trains(tmp_path, reference):
    base = weights(reference)
    run(small_cfg(init=str(reference / "model"), steps_sensitive=0, steps_insensitive=0, steps_joint=3,
                  freeze_patterns=True), tmp_path / "frozen", progress=False)
    tuned = weights(tmp_path / "frozen")
    patterns = [k for k in tuned if "_patterns." in k]
    assert patterns, sorted(tuned)
    for k in patterns:
        assert torch.equal(tuned[k], base[k]), k
    moved = [k for k in tuned if k not in patterns and not torch.equal(tuned[k], base[k])]
    assert moved and all("_patterns." not in k for k in moved)
    assert load_model(tmp_path / "frozen" / "model").card["train_config"]["freeze_patterns"] is True
    with pytest.raises(FormatError, match="freeze_patterns"):
        TrainConfig(rig=LITE, freeze_patterns="yes").validate()


def test_pattern_lr_moves_the_patterns_at_their_own_rate(tmp_path, reference):
    """Adam's first step moves every parameter with a gradient by its group's rate (``m / sqrt(v)`` is
    the gradient's sign), so one step from the same start measures each group's rate."""
    base = weights(reference)
    run(small_cfg(init=str(reference / "model"), steps_sensitive=0, steps_insensitive=0, steps_joint=1,
                  lr=1e-7, pattern_lr=1e-3), tmp_path / "ft", progress=False)
    tuned = weights(tmp_path / "ft")
    for key in tuned:
        step = (tuned[key].double() - base[key].double()).abs()
        moved = step[step > 0]
        assert moved.numel() > 0.5 * step.numel(), key
        want = 1e-3 if "_patterns." in key else 1e-7
        assert torch.allclose(moved.median(), torch.tensor(want, dtype=torch.float64), rtol=0.05), (key, moved.median())
    with pytest.raises(FormatError, match="pattern_lr"):
        TrainConfig(rig=LITE, freeze_patterns=True, pattern_lr=1e-3).validate()
    with pytest.raises(FormatError, match="pattern_lr"):
        TrainConfig(rig=LITE, pattern_lr=-1.0).validate()


def test_resume_with_a_pattern_lr_is_exact(tmp_path, reference):
    cfg = dict(pattern_lr=3e-3)
    run(small_cfg(**cfg), tmp_path / "ref", progress=False)
    run(small_cfg(**cfg), tmp_path / "cut", progress=False, stop_at=11)  # inside the joint phase, with Adam state
    run(small_cfg(**cfg), tmp_path / "cut", resume=True, progress=False)
    assert_same_weights(weights(tmp_path / "cut"), weights(tmp_path / "ref"))
    assert not torch.equal(weights(tmp_path / "ref")["sensitive_patterns.weight"],  # the rate reached the run
                           weights(reference)["sensitive_patterns.weight"])
    assert json.loads((tmp_path / "ref" / "config.json").read_text())["config"]["pattern_lr"] == 3e-3


def test_the_consistency_term_scores_its_clusters_and_leaves_the_main_batch_as_it_was():
    """With ``consistency_weight`` each draw appends clusters of neighbours after the unchanged main
    batch, and the joint loss is ``L_main`` of the main batch plus the weighted consistency of the
    clusters (the pre-training phases score the main batch only)."""
    import numpy as np

    from lumimvs.model.loss import consistency_loss, e1_loss
    from lumimvs.model.network import FeatureNet
    from lumimvs.train.loop import phase_loss

    plain = lightstage.LightstageTask(small_cfg(k=6))
    cfg = small_cfg(k=6, consistency_weight=2.5, consistency_clusters=2, consistency_cluster_size=3)
    task = lightstage.LightstageTask(cfg)
    x0, v0 = plain.sampler(np.random.default_rng(4))()
    x, v = task.sampler(np.random.default_rng(4))()
    assert x.shape[0] == 6 + 2 * 3 and v.shape[0] == 6 + 2 * 3
    np.testing.assert_array_equal(x[:6], x0)
    np.testing.assert_array_equal(v[:6], v0)
    for g in range(2):  # a cluster is seen at one pair of angles
        rows = v[6 + 3 * g: 9 + 3 * g]
        np.testing.assert_array_equal(rows, np.broadcast_to(rows[:1], rows.shape))
    net = FeatureNet(task.network_config()).eval()
    xt, vt = torch.from_numpy(x), torch.from_numpy(v)
    with torch.no_grad():
        loss, main = phase_loss(net, "joint", xt, vt, task.config)
        h = net(xt, vt)
        hc = h[6:].reshape(2, 3, 2, -1)
        want_main = e1_loss(h[:6, 0], h[:6, 1])
        reg = cfg.lam * torch.linalg.norm(net.combine_weight)
        want = want_main + reg + 2.5 * consistency_loss(hc[:, :, 0], hc[:, :, 1])
        assert float(main) == pytest.approx(float(want_main), rel=1e-6)
        assert float(loss) == pytest.approx(float(want), rel=1e-6)
        pre, pre_main = phase_loss(net, "sensitive", xt, vt, task.config)
        hs = net(xt, vt, branch="sensitive")[:6]
        assert float(pre) == float(pre_main) == pytest.approx(float(e1_loss(hs[:, 0], hs[:, 1])), rel=1e-6)
    assert lightstage.consistency_sampling(small_cfg()) is None
    s = lightstage.consistency_sampling(cfg)
    assert (s.cluster_size, s.cluster_radius, s.max_pair_angle) == (3, 2.0, 50.0)


def test_a_run_with_the_consistency_term_resumes_exactly(tmp_path):
    cfg = dict(consistency_weight=5.0, consistency_clusters=2, consistency_cluster_size=3)
    run(small_cfg(**cfg), tmp_path / "ref", progress=False)
    run(small_cfg(**cfg), tmp_path / "cut", progress=False, stop_at=11)
    run(small_cfg(**cfg), tmp_path / "cut", resume=True, progress=False)
    assert_same_weights(weights(tmp_path / "cut"), weights(tmp_path / "ref"))
    with pytest.raises(FormatError, match="consistency_cluster_size"):
        TrainConfig(rig=LITE, consistency_cluster_size=1).validate()
