"""lumimvs train / evaluate-model / patterns: outputs and exit codes."""

from __future__ import annotations

import json

import pytest
import torch

from lumimvs.cli import main
from lumimvs.model import load_exported_patterns, load_model

LITE = "lightstage-lite"
QUICK = ["--steps-sensitive", "2", "--steps-insensitive", "2", "--steps-joint", "3", "--eval-batches", "2",
         "--threads", "2", "--device", "cpu", "--quiet"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "run"
    assert main(["train", "--rig", LITE, "--out", str(out), *QUICK]) == 0
    return out


def test_train_writes_a_run(trained, capsys):
    assert (trained / "config.json").is_file() and (trained / "checkpoints" / "last.pt").is_file()
    net = load_model(trained / "model")
    assert net.card["steps"]["total"] == 7 and net.card["rig_name"] == LITE


def test_train_steps_split_and_options(tmp_path):
    out = tmp_path / "run"
    assert main(["train", "--rig", LITE, "--out", str(out), "--steps", "5", "--m-sensitive", "5",
                 "--m-insensitive", "3", "--eval-batches", "2", "--quiet", "--lr", "1e-3"]) == 0
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert (cfg["steps_sensitive"], cfg["steps_insensitive"], cfg["steps_joint"]) == (1, 1, 3)
    assert cfg["network"]["m_sensitive"] == 5 and cfg["lr"] == 1e-3
    # a finished run resumes without options (taken from config.json)
    assert main(["train", "--out", str(out), "--resume", "--quiet"]) == 0


def test_train_resume_and_bad_input(trained, tmp_path, capsys):
    assert main(["train", "--rig", LITE, "--out", str(trained), *QUICK]) == 2  # exists
    assert "--resume" in capsys.readouterr().err
    assert main(["train", "--out", str(trained), "--resume", "--lr", "0.5", "--quiet"]) == 2
    assert "different configuration" in capsys.readouterr().err
    assert main(["train", "--out", str(tmp_path / "new"), "--quiet"]) == 2  # no --rig
    assert main(["train", "--rig", "no-such-rig", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "no-such-rig" in capsys.readouterr().err
    assert main(["train", "--rig", LITE, "--out", str(tmp_path / "y"), "--steps", "0"]) == 2
    assert main(["train", "--out", str(tmp_path / "none"), "--resume"]) == 2
    assert main(["train", "--rig", LITE, "--out", str(trained), "--resume", "--overwrite"]) == 2
    assert main(["train", "--rig", LITE, "--out", str(tmp_path / "z"), "--device", "tpu", "--quiet"]) == 2
    if not torch.cuda.is_available():
        assert main(["train", "--rig", LITE, "--out", str(tmp_path / "z"), "--device", "cuda", "--quiet"]) == 2
        assert "CUDA is not available" in capsys.readouterr().err
    for name in "xyz":  # refused before anything was written
        assert not (tmp_path / name).exists()


def test_train_resume_with_corrupt_checkpoint(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--rig", LITE, "--out", str(out), *QUICK, "--checkpoint-every", "2"]) == 0
    ck = out / "checkpoints" / "last.pt"
    ck.write_bytes(ck.read_bytes()[:1000])
    assert main(["train", "--out", str(out), "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(ck) in err and len(err.strip().splitlines()) == 1


def test_evaluate_model_json(trained, capsys):
    capsys.readouterr()
    assert main(["evaluate-model", "--model", str(trained / "model"), "--json", "--batches", "3"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(res) >= {"l_main", "stderr", "k", "batches"} and res["k"] == 25 and res["batches"] == 3
    from lumimvs.model.network import load_model
    from lumimvs.rig import get_preset
    from lumimvs.train.evaluate import evaluate_model

    lite = get_preset("lightstage-lite")
    net = load_model(trained / "model", rig=lite)
    assert res["l_main"] == evaluate_model(net, lite, n_batches=3)["l_main"]
    capsys.readouterr()
    assert main(["evaluate-model", "--model", str(trained / "model"), "--json", "--batches", "3",
                 "--conductor-share", "0.5", "--conductor-fresnel", "schlick"]) == 0
    metal = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    from lumimvs.render.sampling import SamplingConfig

    want = evaluate_model(net, lite, n_batches=3, sampling=SamplingConfig(conductor_share=0.5, conductor_fresnel="schlick"))
    assert metal["l_main"] == want["l_main"] != res["l_main"] and metal["conductor_share"] == 0.5
    assert main(["evaluate-model", "--model", str(trained), "--batches", "2", "--rig", LITE]) == 0  # a run folder
    assert "L_main" in capsys.readouterr().out
    assert main(["evaluate-model", "--model", str(trained / "model"), "--json", "--batches", "3", "--occlusion", "1"]) == 0
    occ = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert occ["occlusion"] == 1 and occ["l_main"] != res["l_main"]  # other held-out lumitexels, same points
    assert main(["evaluate-model", "--model", str(trained / "model"), "--json", "--batches", "3",
                 "--max-pair-angle", "20"]) == 0
    near = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert near["max_pair_angle"] == 20 and near["l_main"] != res["l_main"]  # other second views
    assert main(["evaluate-model", "--model", str(trained / "model"), "--json", "--batches", "3",
                 "--cluster-size", "5", "--cluster-radius", "2"]) == 0
    clus = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert clus["cluster_size"] == 5 and clus["cluster_radius"] == 2 and clus["l_main"] != res["l_main"]


def test_evaluate_model_errors(trained, tmp_path, capsys):
    assert main(["evaluate-model", "--model", str(trained / "model"), "--occlusion", "1.5"]) == 2
    assert main(["evaluate-model", "--model", str(trained / "model"), "--max-pair-angle", "0"]) == 2
    assert main(["evaluate-model", "--model", str(trained / "model"), "--rig", "lightstage-paper"]) == 2
    assert "trained for rig" in capsys.readouterr().err
    assert main(["evaluate-model", "--model", str(tmp_path / "missing")]) == 2
    assert "model.json" in capsys.readouterr().err
    assert main(["evaluate-model", "--model", str(trained / "model"), "--batches", "1"]) == 2
    # no --model: the shipped model (or a clear error where a checkout ships none)
    from lumimvs.model.network import DEFAULT_MODEL_DIR

    assert main(["evaluate-model", "--batches", "2"]) == (0 if (DEFAULT_MODEL_DIR / "model.json").exists() else 2)


def test_patterns_export(trained, tmp_path, capsys):
    out = tmp_path / "patterns"
    assert main(["patterns", "--model", str(trained / "model"), "--out", str(out)]) == 0
    doc = json.loads((out / "patterns.json").read_text())
    assert doc["n_patterns"] == 8 and doc["branches"] == {"sensitive": [0, 1, 2], "insensitive": [3, 4, 5, 6, 7]}
    assert doc["rig_name"] == LITE and len(list(out.glob("*.png"))) == 16
    pos, neg, sp, sn = load_exported_patterns(out)
    W = load_model(trained / "model").pattern_matrix().detach().numpy()
    assert abs(sp[:, None] * pos - sn[:, None] * neg - W).max() < 1e-6
    assert main(["patterns", "--model", str(trained / "model"), "--out", str(out)]) == 2  # exists
    assert "--overwrite" in capsys.readouterr().err
    assert main(["patterns", "--model", str(trained / "model"), "--out", str(out), "--overwrite"]) == 0
    assert main(["patterns", "--model", str(trained / "model"), "--out", str(tmp_path / "p2"),
                 "--rig", "lightstage-paper"]) == 2


def test_train_init_puts_steps_into_the_joint_phase(trained, tmp_path):
    out = tmp_path / "ft"
    assert main(["train", "--rig", LITE, "--out", str(out), "--init", str(trained / "model"), "--steps", "3",
                 "--occlusion", "0.3", "--max-pair-angle", "50", "--cluster-size", "5", "--eval-batches", "2", "--threads", "2",
                 "--quiet"]) == 0
    card = load_model(out / "model").card
    assert card["steps"] == {"sensitive": 0, "insensitive": 0, "joint": 3, "total": 3, "total_with_init": 10}
    assert card["train_config"]["max_pair_angle"] == 50 and card["train_config"]["cluster_size"] == 5
    assert card["train_config"]["occlusion"] == 0.3 and card["init_model"]["model"] == str(trained / "model")


def test_noise_and_randomisation_options(trained, tmp_path, capsys):
    model = str(trained / "model")
    capsys.readouterr()
    assert main(["evaluate-model", "--model", model, "--json", "--batches", "2", "--noise", "physical",
                 "--full-well", "100", "--relative-noise", "0.1", "--outlier-share", "0.01"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["sensor_noise"]["full_well"] == 100 and res["sensor_noise"]["outlier_share"] == 0.01
    assert main(["evaluate-model", "--model", model, "--json", "--batches", "2", "--led-gain", "0.1",
                 "--interreflection", "0.5"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["led_gain_sigma"] == 0.1 and res["interreflection"] == 0.5
    # a physical-noise option without --noise physical is a usage error naming it
    assert main(["evaluate-model", "--model", model, "--full-well", "100"]) == 2
    assert "--full-well" in capsys.readouterr().err
    assert main(["train", "--rig", LITE, "--out", str(tmp_path / "x"), "--read-noise", "2", "--quiet"]) == 2
    assert not (tmp_path / "x").exists()
    out = tmp_path / "run"
    assert main(["train", "--rig", LITE, "--out", str(out), *QUICK, "--noise", "physical", "--full-well", "500",
                 "--view-gain", "0.05", "--checkpoint-every", "2"]) == 0
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert cfg["sensor_noise"]["full_well"] == 500 and cfg["sensor_noise"]["read_noise"] == 3.0
    assert cfg["view_gain_sigma"] == 0.05
    assert main(["train", "--out", str(out), "--resume", "--quiet"]) == 0  # the run's noise is kept
    assert main(["train", "--out", str(out), "--resume", "--quiet", "--full-well", "600"]) == 2
    assert "different configuration" in capsys.readouterr().err


def test_resume_with_a_missing_checkpoint_names_it(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--rig", LITE, "--out", str(out), *QUICK]) == 0
    (out / "checkpoints" / "last.pt").unlink()
    capsys.readouterr()
    assert main(["train", "--out", str(out), "--resume", "--quiet"]) == 2
    assert "last.pt" in capsys.readouterr().err


# ---------------------------------------------------------------------- the generated options
# `lumimvs train`'s options are generated from TrainConfig (lumimvs.cli_config). The configurations
# below are what the hand-written options made for the same argv before (captured from that code;
# each as its difference from TrainConfig() or from the resumed run's config, and sensor_noise as its
# difference from SensorNoiseConfig()): the generator must make the same.
SAME_AS_BEFORE_NEW = [
    ([], {}),
    (["--steps", "5"], {"steps_sensitive": 1, "steps_insensitive": 1, "steps_joint": 3}),
    (["--steps", "500000", "--branch", "sensitive"],
     {"steps_sensitive": 0, "steps_insensitive": 0, "steps_joint": 500000,
      "network": {"branch": "sensitive", "m_insensitive": 0}}),
    (["--branch", "insensitive", "--steps", "9"],
     {"steps_sensitive": 0, "steps_insensitive": 0, "steps_joint": 9,
      "network": {"branch": "insensitive", "m_sensitive": 0}}),
    (["--branch", "both", "--m-insensitive", "0"], {"network": {"m_insensitive": 0, "branch": "both"}}),
    (["--steps", "10", "--init", "default", "--freeze-patterns"],
     {"steps_sensitive": 0, "steps_insensitive": 0, "steps_joint": 10, "init": "default", "freeze_patterns": True}),
    (["--steps", "10", "--steps-joint", "7", "--k", "30", "--lr", "1e-3", "--lam", "0", "--m-sensitive", "5",
      "--m-insensitive", "3", "--seed", "4", "--device", "cpu", "--threads", "2", "--checkpoint-every", "10",
      "--log-every", "5", "--eval-batches", "3", "--steps-sensitive", "2", "--steps-insensitive", "0"],
     {"steps_sensitive": 2, "steps_insensitive": 0, "steps_joint": 7, "k": 30, "lr": 0.001, "lam": 0.0, "seed": 4,
      "network": {"m_sensitive": 5, "m_insensitive": 3}, "checkpoint_every": 10, "log_every": 5, "eval_batches": 3,
      "device": "cpu", "threads": 2}),
    (["--occlusion", "0.5", "--metal-share", "0.25", "--max-pair-angle", "45", "--cluster-size", "5",
      "--cluster-radius", "2", "--led-gain", "0.05", "--view-gain", "0.05", "--interreflection", "0.5",
      "--interreflection-strength", "0.2"],
     {"occlusion": 0.5, "metal_share": 0.25, "max_pair_angle": 45.0, "cluster_size": 5, "cluster_radius": 2.0,
      "led_gain_sigma": 0.05, "view_gain_sigma": 0.05, "interreflection": 0.5, "interreflection_strength": 0.2}),
    (["--noise", "physical"], {"sensor_noise": {}}),
    (["--noise", "physical", "--full-well", "500", "--read-noise", "2", "--headroom", "1.5", "--relative-noise", "0.1",
      "--gain-noise", "0.02", "--outlier-share", "0.01", "--outlier-kind", "salt", "--outlier-scale", "0.1"],
     {"sensor_noise": {"full_well": 500.0, "read_noise": 2.0, "headroom": 1.5, "relative_sigma": 0.1,
                       "gain_sigma": 0.02, "outlier_share": 0.01, "outlier_kind": "salt", "outlier_scale": 0.1}}),
    (["--noise", "multiplicative"], {}),
    (["--stop-at", "7", "--quiet", "--overwrite"], {}),
    (["--ddp", "--device", "cpu"], {"device": "cpu"}),
]
SAME_AS_BEFORE_RESUME = [
    (["--resume"], {}),
    (["--resume", "--threads", "3", "--device", "cpu"], {"device": "cpu", "threads": 3}),
    (["--resume", "--full-well", "600"], {"sensor_noise": {"full_well": 600.0}}),
    (["--resume", "--noise", "multiplicative"], {"sensor_noise": None}),
    (["--resume", "--noise", "physical", "--read-noise", "1"], {"sensor_noise": {"full_well": 500.0, "read_noise": 1.0}}),
    (["--resume", "--steps", "20"], {"steps_joint": 20}),  # the run is a fine-tune: all joint
    (["--resume", "--branch", "sensitive"], None),  # exit 2: the run's network has 5 insensitive measurements
    (["--resume", "--rig", "lightstage-paper", "--init", "x"], {"rig": "lightstage-paper", "init": "x"}),
]
REFUSED_BEFORE_ANY_WORK = [
    ["--read-noise", "2"], ["--noise", "multiplicative", "--outlier-kind", "salt"], ["--steps", "0"], ["--k", "1"],
    ["--occlusion", "nan"], ["--max-pair-angle", "0"], ["--lr", "0"], ["--resume", "--overwrite"],
    ["--noise", "physical", "--headroom", "0.5"], ["--outlier-share", "2"], ["--cluster-radius", "inf"],
]


class _FakeDist:
    """What ``init_from_env`` returns under torchrun, without torchrun."""

    is_main = True

    def __init__(self, device):
        self.device = device

    def close(self):
        pass


@pytest.fixture
def stub_run(monkeypatch):
    """``lumimvs train`` with ``run`` stubbed: ``got`` receives the TrainConfig (as a dict) and ``run``'s arguments."""
    import lumimvs.train.distributed as distributed
    import lumimvs.train.trainer as trainer

    got = {}

    def fake_run(cfg, out, **kw):
        got.update(cfg=cfg.to_dict(), kw=kw)
        return out

    monkeypatch.setattr(trainer, "run", fake_run)
    monkeypatch.setattr(distributed, "init_from_env", _FakeDist)
    return got


def _expected(ref: dict, diff: dict) -> dict:
    """``ref`` with ``diff`` on top; ``diff``'s sensor_noise is relative to ``SensorNoiseConfig()``."""
    from lumimvs.model.sensor_noise import SensorNoiseConfig

    out = {**ref, **diff}
    if diff.get("sensor_noise") is not None:
        out["sensor_noise"] = SensorNoiseConfig(**diff["sensor_noise"]).to_dict()
    return out


def _saved_run(path):
    """A run folder with a config.json (a fine-tune with physical noise and a 5 + 5 network) to resume."""
    from lumimvs.train.config import TrainConfig
    from lumimvs.train.tasks.lightstage import CONFIG_FORMAT, resolve_rig

    path.mkdir()
    cfg = TrainConfig(rig=LITE, lr=1e-3, freeze_patterns=True, init="default", steps_sensitive=0,
                      steps_insensitive=0, steps_joint=50, sensor_noise={"full_well": 500.0},
                      network={"m_sensitive": 5}, metal_share=0.25).resolved(resolve_rig(LITE))
    (path / "config.json").write_text(json.dumps({"format": CONFIG_FORMAT, "config": cfg.to_dict()}))
    return cfg.to_dict()


@pytest.mark.parametrize("argv, phases", [
    ([], (0, 0, 500000)),  # the paper's 500 K, all joint
    (["--steps-joint", "7"], (0, 0, 7)),  # the branch phases do not come back at their defaults
    (["--steps-insensitive", "3", "--steps-joint", "7"], (0, 3, 7)),
    (["--steps", "10"], (0, 0, 10)),
])
def test_a_fine_tune_trains_only_the_joint_phase_unless_told(argv, phases, stub_run, tmp_path):
    assert main(["train", "--rig", LITE, "--out", str(tmp_path / "run"), "--init", "default", *argv]) == 0
    cfg = stub_run["cfg"]
    assert (cfg["steps_sensitive"], cfg["steps_insensitive"], cfg["steps_joint"]) == phases


@pytest.mark.parametrize("argv, diff", SAME_AS_BEFORE_NEW, ids=[" ".join(a) or "none" for a, _ in SAME_AS_BEFORE_NEW])
def test_generated_options_make_the_config_the_old_options_made(argv, diff, stub_run, tmp_path):
    from lumimvs.train.config import TrainConfig

    assert main(["train", "--rig", LITE, "--out", str(tmp_path / "run"), *argv]) == 0
    assert stub_run["cfg"] == _expected(TrainConfig().to_dict(), {"rig": LITE, **diff})
    kw = stub_run["kw"]
    assert (kw["resume"], kw["overwrite"], kw["progress"], kw["stop_at"]) == (
        False, "--overwrite" in argv, "--quiet" not in argv, 7 if "--stop-at" in argv else None)
    assert isinstance(kw["dist"], _FakeDist) == ("--ddp" in argv)


@pytest.mark.parametrize("argv, diff", SAME_AS_BEFORE_RESUME, ids=[" ".join(a) for a, _ in SAME_AS_BEFORE_RESUME])
def test_generated_options_on_resume_change_what_the_old_ones_changed(argv, diff, stub_run, tmp_path):
    base = _saved_run(tmp_path / "run")
    rc = main(["train", "--out", str(tmp_path / "run"), *argv])
    if diff is None:
        assert rc == 2 and not stub_run
        return
    assert rc == 0 and stub_run["kw"]["resume"]
    assert stub_run["cfg"] == _expected(base, diff)


@pytest.mark.parametrize("argv", REFUSED_BEFORE_ANY_WORK, ids=" ".join)
def test_bad_options_are_refused_before_any_work(argv, stub_run, tmp_path):
    assert main(["train", "--rig", LITE, "--out", str(tmp_path / "run"), *argv]) == 2
    assert not stub_run and not (tmp_path / "run").exists()


def test_presets_are_valid_and_need_no_rig(stub_run, tmp_path):
    from lumimvs.cli_config import with_values
    from lumimvs.train.commands import TRAIN_PRESETS
    from lumimvs.train.config import TrainConfig

    assert set(TRAIN_PRESETS) >= {"paper", "quick"}
    for name, preset in TRAIN_PRESETS.items():
        assert main(["train", "--preset", name, "--out", str(tmp_path / name)]) == 0
        want = TrainConfig.from_dict(with_values(TrainConfig().to_dict(), preset.values))
        assert stub_run["cfg"] == want.to_dict()
        want.validate()
    # the paper's preset is the README's full training
    main(["train", "--preset", "paper", "--out", str(tmp_path / "a")])
    paper = stub_run["cfg"]
    main(["train", "--rig", "lightstage-paper", "--steps", "500000", "--out", str(tmp_path / "b")])
    assert stub_run["cfg"] == paper


def test_explicit_options_override_the_preset(stub_run, tmp_path):
    out = str(tmp_path / "run")
    assert main(["train", "--preset", "quick", "--out", out, "--steps-joint", "5", "--rig", "lightstage-paper",
                 "--k", "30"]) == 0
    cfg = stub_run["cfg"]
    assert (cfg["rig"], cfg["steps_sensitive"], cfg["steps_joint"], cfg["k"], cfg["eval_batches"]) == (
        "lightstage-paper", 100, 5, 30, 20)
    assert main(["train", "--preset", "quick", "--out", out, "--steps", "10"]) == 0
    assert [stub_run["cfg"][f"steps_{p}"] for p in ("sensitive", "insensitive", "joint")] == [2, 2, 6]
    assert main(["train", "--preset", "finetune-metal", "--out", out, "--steps", "1000", "--metal-share", "0.5",
                 "--no-freeze-patterns"]) == 0
    cfg = stub_run["cfg"]
    assert (cfg["init"], cfg["steps_sensitive"], cfg["steps_joint"], cfg["metal_share"]) == ("default", 0, 1000, 0.5)
    assert main(["train", "--preset", "nope", "--out", out]) == 2


# what `evaluate-model` passed and printed with the hand-written options (captured from that code; the
# model and the evaluation stubbed): the sampler's options are now SamplingConfig's, generated
SAME_AS_BEFORE_EVALUATE = [
    (["--json"], {}, None, '{"l_main": 1.0, "stderr": 0.1, "branch": "both", "k": 25, "batches": 200, "model": "m", '
     '"occlusion": 0.0, "metal_share": 0.0, "max_pair_angle": null, "cluster_size": 1, "cluster_radius": 3.0}'),
    (["--json", "--occlusion", "0.5", "--metal-share", "0.25", "--max-pair-angle", "45", "--cluster-size", "5",
      "--cluster-radius", "2", "--k", "30", "--batches", "3", "--branch", "sensitive"],
     {"occlusion": 0.5, "metal_share": 0.25, "max_pair_angle": 45.0, "cluster_size": 5, "cluster_radius": 2.0}, None,
     '{"l_main": 1.0, "stderr": 0.1, "branch": "sensitive", "k": 30, "batches": 3, "model": "m", "occlusion": 0.5, '
     '"metal_share": 0.25, "max_pair_angle": 45.0, "cluster_size": 5, "cluster_radius": 2.0}'),
    (["--json", "--led-gain", "0.1", "--interreflection", "0.5"], {"led_gain_sigma": 0.1, "interreflection": 0.5}, None,
     '{"l_main": 1.0, "stderr": 0.1, "branch": "both", "k": 25, "batches": 200, "model": "m", "occlusion": 0.0, '
     '"metal_share": 0.0, "max_pair_angle": null, "cluster_size": 1, "cluster_radius": 3.0, "led_gain_sigma": 0.1, '
     '"interreflection": 0.5}'),
    (["--noise", "physical", "--gain-noise", "0.1", "--led-gain", "0.1", "--max-pair-angle", "20", "--cluster-size", "3"],
     {"led_gain_sigma": 0.1, "max_pair_angle": 20.0, "cluster_size": 3}, {"gain_sigma": 0.1},
     "L_main = 1.00 +- 0.10 (k = 25, 200 batches, branch both, rig lightstage-lite, occlusion 0, metal share 0, "
     "pairs within 20 deg, clusters of 3 within 3 mm, physical noise {'full_well': 20000.0, 'read_noise': 3.0, "
     "'headroom': 1.25, 'relative_sigma': 0.0, 'gain_sigma': 0.1, 'outlier_share': 0.0, 'outlier_kind': 'student_t', "
     "'outlier_scale': 0.05, 'outlier_dof': 3}, led_gain_sigma 0.1)"),
]


@pytest.mark.parametrize("argv, sampling, noise, printed", SAME_AS_BEFORE_EVALUATE,
                         ids=[" ".join(a) for a, *_ in SAME_AS_BEFORE_EVALUATE])
def test_evaluate_model_generated_options_same_as_before(argv, sampling, noise, printed, monkeypatch, capsys):
    import lumimvs.train.commands as commands
    import lumimvs.train.evaluate as evaluate
    from lumimvs.model.sensor_noise import SensorNoiseConfig
    from lumimvs.render.sampling import SamplingConfig
    from lumimvs.rig import load_rig

    got = {}

    def fake_evaluate(net, rig, **kw):
        got.update(kw)
        return {"l_main": 1.0, "stderr": 0.1, "branch": kw["branch"] or "both", "k": kw["k"], "batches": kw["n_batches"]}

    monkeypatch.setattr(commands, "_load", lambda model_dir, rig_spec: (torch.nn.Identity(), load_rig(LITE)))
    monkeypatch.setattr(evaluate, "evaluate_model", fake_evaluate)
    capsys.readouterr()
    assert main(["evaluate-model", "--model", "m", *argv]) == 0
    assert got["sampling"] == SamplingConfig(**sampling)
    assert got["sensor_noise"] == (None if noise is None else SensorNoiseConfig(**noise))
    assert capsys.readouterr().out.strip() == printed


def test_a_fine_tune_takes_its_init_models_measurement_split(tmp_path):
    """A 5 + 5 model fine-tuned without --m-sensitive / --m-insensitive: the run takes the split from the
    init model's card (before, the defaults' 3 + 5 made the run refuse its own init model); options
    given still win, and a split that is not the init model's is refused naming its card."""
    five = tmp_path / "five"
    assert main(["train", "--rig", LITE, "--out", str(five), *QUICK, "--m-sensitive", "5", "--m-insensitive", "5"]) == 0
    ft = tmp_path / "ft"
    assert main(["train", "--rig", LITE, "--out", str(ft), "--init", str(five / "model"), "--steps", "2",
                 "--eval-batches", "2", "--quiet"]) == 0
    card = load_model(ft / "model").card
    assert (card["config"]["m_sensitive"], card["config"]["m_insensitive"]) == (5, 5)
    assert main(["train", "--rig", LITE, "--out", str(tmp_path / "bad"), "--init", str(five / "model"), "--steps", "2",
                 "--m-sensitive", "3", "--quiet"]) == 2
