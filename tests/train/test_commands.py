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
    assert 40 < res["l_main"] < 90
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
