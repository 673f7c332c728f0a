"""``lumimvs diligent synth | show | train`` and the DiLiGenT-MV trainer (sampler, resume)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lumimvs.cli import main
from lumimvs.datasets import diligent_samples as dsamples
from lumimvs.datasets import diligent_train as dtrain
from lumimvs.datasets.diligent_mv import open_object
from lumimvs.model.network import load_model
from lumimvs.train.runs import ConfigMismatchError

SMALL_NET = {"sensitive_widths": [32, 32], "insensitive_pre_widths": [32, 8], "insensitive_post_widths": [32]}


@pytest.fixture
def root(egg_root):
    return egg_root


def test_synth_and_show(root, capsys):
    assert main(["diligent", "show", "--root", str(root), "--object", "egg", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert (s["views"], s["width"], s["height"]) == (12, 64, 54)
    np.testing.assert_allclose(s["turntable_deg"], np.arange(0, 360, 30), atol=1e-7)
    np.testing.assert_allclose(s["turntable_axis"], [0, 0, 1], atol=1e-9)
    assert s["light_off_axis_deg"][1] < 45 and s["camera_distance_mm"] == pytest.approx(1500, abs=1)
    assert main(["diligent", "show", "--root", str(root), "--object", "egg"]) == 0
    assert "12 x 96 photos, 64 x 54" in capsys.readouterr().out
    # refuses to overwrite; names the folder
    assert main(["diligent", "synth", "--out", str(root), "--object", "egg", "--size", "64", "54", "--views", "12",
                 "--quiet"]) == 2
    assert "eggPNG: exists; pass --overwrite" in capsys.readouterr().err
    assert main(["diligent", "show", "--root", str(root), "--object", "bear"]) == 2
    assert "bearPNG: no such folder (objects here: egg)" in capsys.readouterr().err


def test_sampler_matches_a_direct_rendering(root):
    """A sample is the point's shading under the view's own lights in that view's camera frame."""
    from lumimvs.render.ggx import ggx_brdf

    obj = open_object(root, "egg")
    setup = dsamples.DiligentSetup.from_object(obj, 12)
    assert len(setup.lights) == 12 and setup.light_dirs.shape == (12, 12, 3)
    b = dsamples.sample_diligent_batch(setup, 6, np.random.default_rng(5))
    assert b.x.shape == (6, 2, 12) and np.all(b.views[:, 0] != b.views[:, 1])
    np.testing.assert_allclose(b.view_spec, setup.view_spec[b.views], atol=1e-7)
    # redo point 0 by hand: same draws, per-light loop, the textbook formula
    rng = np.random.default_rng(5)
    from lumimvs.render.sampling import SamplingConfig, sample_points
    p = sample_points(rng, 6, None, SamplingConfig(working_volume=tuple(map(tuple, setup.bounds))))
    for j in range(2):
        v = b.views[0, j]
        R, t = obj.views[v].R, obj.views[v].t
        n, tg = R @ p.normal[0], R @ p.tangent[0]
        pc = R @ p.position[0] + t
        wo = -pc / np.linalg.norm(pc)
        assert n @ wo > 0                                  # the point faces the camera in both views
        frame = np.stack([tg, np.cross(n, tg), n])
        for li, light in enumerate(obj.views[v].light_dirs[setup.lights]):
            f = ggx_brdf(frame @ light, frame @ wo, p.rho_d[0], p.rho_s[0], p.alpha_x[0], p.alpha_y[0])
            assert b.x[0, j, li] == pytest.approx(float(f) * max(0.0, float(n @ light)), rel=1e-5, abs=1e-7)


def test_light_subsets_fixed_and_spread(root):
    dirs = open_object(root, "egg").views[0].light_dirs
    np.testing.assert_array_equal(dsamples.light_subset(dirs, 96), np.arange(96))
    four = dsamples.light_subset(dirs, 4)
    assert len(set(four)) == 4
    np.testing.assert_array_equal(four, dsamples.light_subset(dirs, 4))
    # farthest-point: the 4 lights are far apart (the grid's centre light and three corners)
    cos = dirs[four] @ dirs[four].T
    assert np.degrees(np.arccos(cos[np.triu_indices(4, 1)].max())) > 40
    for n in dsamples.SWEEP_LIGHTS:
        s = dsamples.light_subset(dirs, n)
        assert len(np.unique(s)) == n


def test_train_cli_writes_raw_mode_model(root, tmp_path, capsys):
    run = tmp_path / "run"
    args = ["diligent", "train", "--root", str(root), "--object", "egg", "--out", str(run), "--steps", "5",
            "--lights", "24", "--eval-batches", "2", "--threads", "1", "--quiet"]
    assert main(args) == 0
    assert "held-out L_main" in capsys.readouterr().out
    net = load_model(run / "model")
    assert net.config.raw_mode and net.config.raw_inputs == 24 and net.config.noise_sigma == 0.05
    assert net.sensitive_patterns is None and net.insensitive_patterns is None
    assert net.card["diligent"]["lights"] == dsamples.light_subset(open_object(root, "egg").views[0].light_dirs, 24).tolist()
    assert net.card["steps"]["total"] == 5
    log = [json.loads(ln) for ln in (run / "log.jsonl").read_text().splitlines()]
    assert log[-1]["step"] == 5 and log[-1]["phase"] == "joint"
    assert main(args) == 2                                     # an existing run: resume or overwrite
    assert "--resume" in capsys.readouterr().err


def test_resume_is_exact(root, tmp_path):
    base = dict(root=str(root), object="egg", lights=8, steps_sensitive=2, steps_insensitive=2, steps_joint=3,
                k=6, network=SMALL_NET, eval_batches=2, threads=1, checkpoint_every=100)
    torch.set_num_threads(1)
    whole = dtrain.run(dtrain.DiligentTrainConfig(**base), tmp_path / "a", progress=False)
    cut = dtrain.run(dtrain.DiligentTrainConfig(**base), tmp_path / "b", progress=False, stop_at=3)
    assert not (cut / "model").exists()
    dtrain.run(dtrain.DiligentTrainConfig(**base), tmp_path / "b", resume=True, progress=False)
    a, b = load_model(whole / "model"), load_model(tmp_path / "b" / "model")
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k
    # other data or settings: refused
    with pytest.raises(ConfigMismatchError, match="lights"):
        dtrain.run(dtrain.DiligentTrainConfig(**{**base, "lights": 12}), tmp_path / "b", resume=True, progress=False)


def test_resume_without_a_checkpoint_is_refused(root, tmp_path):
    from lumimvs.train.checkpoint import CheckpointError

    base = dict(root=str(root), object="egg", lights=8, steps_sensitive=2, steps_insensitive=2, steps_joint=3,
                k=6, network=SMALL_NET, eval_batches=2, threads=1, checkpoint_every=100)
    cut = dtrain.run(dtrain.DiligentTrainConfig(**base), tmp_path / "b", progress=False, stop_at=3)
    (cut / "checkpoints" / "last.pt").unlink()
    log = (cut / "log.jsonl").read_bytes()
    with pytest.raises(CheckpointError, match="last.pt"):
        dtrain.run(dtrain.DiligentTrainConfig(**base), cut, resume=True, progress=False)
    assert (cut / "log.jsonl").read_bytes() == log  # nothing rewritten
