"""Held-out evaluation: the paper's L_main on a fixed seeded set."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from lumimvs.model import FeatureNet, NetworkConfig, RigMismatchError
from lumimvs.rig import get_preset
from lumimvs.train.evaluate import EVAL_SEED, evaluate_model, heldout_rng

K_LN_K = 25 * math.log(25)  # 80.47


@pytest.fixture(scope="module")
def lite():
    return get_preset("lightstage-lite")


def _net(rig, seed=0, **kw):
    torch.manual_seed(seed)
    return FeatureNet(NetworkConfig(n_leds=rig.n_leds, **kw))


class RandomFeatures(FeatureNet):
    """Features that ignore the input: independent random unit vectors."""

    def forward(self, lumitexels, view_spec, branch=None):
        g = torch.Generator().manual_seed(int(lumitexels.sum().item() * 1e6) % (2**31))
        return F.normalize(torch.randn(*lumitexels.shape[:-1], 16, generator=g), dim=-1)


def test_uninformative_features_score_about_k_ln_k(lite):
    net = RandomFeatures(NetworkConfig(n_leds=lite.n_leds))
    res = evaluate_model(net, lite, n_batches=100)
    # exactly k ln k for equal distances; random unit vectors in 16-d: a little above (~81.0)
    assert K_LN_K - 0.5 < res["l_main"] < K_LN_K + 1.5
    assert res["k"] == 25 and res["batches"] == 100 and res["seed"] == EVAL_SEED


def _reference_l_main(net, rig, n_batches, branch, k=25):
    """L_main recomputed the slow way: the held-out batches drawn again, the paper's E1 loss
    written out per pair in float64 (row and column softmax over negative distances)."""
    from lumimvs.render.sampling import SamplingConfig, sample_training_batch

    rng = heldout_rng(EVAL_SEED)
    losses = []
    net.eval()
    with torch.no_grad():
        for _ in range(n_batches):
            b = sample_training_batch(rig, k, rng, SamplingConfig())
            h = net(torch.from_numpy(b.lumitexels), torch.from_numpy(b.view_spec), branch).double().numpy()
            d = np.array([[np.linalg.norm(h[i, 0] - h[j, 1]) for j in range(k)] for i in range(k)])
            row = [d[i, i] + math.log(np.exp(-d[i]).sum()) for i in range(k)]
            col = [d[j, j] + math.log(np.exp(-d[:, j]).sum()) for j in range(k)]
            losses.append(0.5 * (sum(row) + sum(col)))
    return float(np.mean(losses)), float(np.std(losses, ddof=1))


@pytest.mark.parametrize("branch", [None, "sensitive", "insensitive"])
def test_l_main_equals_the_loss_written_out(lite, branch):
    net = _net(lite)
    res = evaluate_model(net, lite, n_batches=4, branch=branch)
    want, std = _reference_l_main(net, lite, 4, branch or net.config.branch)
    assert res["l_main"] == pytest.approx(want, rel=1e-5)
    assert res["std"] == pytest.approx(std, rel=1e-3) and res["stderr"] == pytest.approx(std / 2, rel=1e-3)
    assert res["branch"] == (branch or net.config.branch)


def test_fixed_set_deterministic_and_mode_restored(lite):
    net = _net(lite)
    net.train()
    a = evaluate_model(net, lite, n_batches=5)
    assert net.training  # restored
    b = evaluate_model(net, lite, n_batches=5)
    assert a == b  # eval mode: no noise; the held-out set is fixed
    c = evaluate_model(net, lite, n_batches=5, seed=EVAL_SEED + 1)
    assert c["l_main"] != a["l_main"]


def test_heldout_stream_differs_from_training(lite):
    from lumimvs.train.tasks.lightstage import TRAIN_STREAM

    train = np.random.default_rng([EVAL_SEED, TRAIN_STREAM]).uniform(size=8)
    held = heldout_rng(EVAL_SEED).uniform(size=8)
    assert not np.allclose(train, held)


def test_model_for_another_rig_is_refused(lite):
    paper = get_preset("lightstage-paper")
    with pytest.raises(RigMismatchError, match="1536"):
        evaluate_model(_net(lite), paper, n_batches=2)
    raw = FeatureNet(NetworkConfig(raw_inputs=96))
    with pytest.raises(RigMismatchError, match="raw-input"):
        evaluate_model(raw, lite, n_batches=2)
    with pytest.raises(ValueError):
        evaluate_model(_net(lite), lite, n_batches=1)


def test_shipped_model_loads_on_cpu_and_matches_its_card():
    import pytest

    from lumimvs.model.network import DEFAULT_MODEL_DIR, load_model
    from lumimvs.rig import get_preset
    from lumimvs.train.evaluate import evaluate_model

    if not (DEFAULT_MODEL_DIR / "model.json").exists():
        pytest.skip("no shipped model in this checkout")
    rig = get_preset("lightstage-paper")
    net = load_model("default", rig=rig)
    card = net.card
    assert card["rig_name"] == "lightstage-paper"
    # a trained model counts its steps; an average (lumimvs average-models) names the trained models in it
    assert card["steps"]["total"] > 0 if "steps" in card else all(e["weights_sha256"] for e in card["average_of"])
    ev = evaluate_model(net, rig, n_batches=card["heldout_loss"]["batches"])
    assert abs(ev["l_main"] - card["heldout_loss"]["l_main"]) < 0.5
    assert ev["l_main"] < 15  # issue 6's target at 8 measurements


def test_physical_noise_is_seeded_and_only_where_asked(lite):
    from lumimvs.model.sensor_noise import SensorNoiseConfig

    net = _net(lite, seed=1)
    clean = evaluate_model(net, lite, n_batches=3)
    cfg = SensorNoiseConfig(full_well=50.0, relative_sigma=0.3)
    a = evaluate_model(net, lite, n_batches=3, sensor_noise=cfg)
    b = evaluate_model(net, lite, n_batches=3, sensor_noise=cfg)
    assert a == b and a["l_main"] != clean["l_main"]  # the noise is part of the fixed held-out set
    assert a["sensor_noise"]["full_well"] == 50.0 and "sensor_noise" not in clean
    assert evaluate_model(net, lite, n_batches=3) == clean  # and does not leak into the clean measure
    single = evaluate_model(net, lite, n_batches=3, sensor_noise=cfg, branch="insensitive")
    assert single["branch"] == "insensitive"


def test_clusters_are_also_scored_by_the_consistency_term(lite):
    """With clusters the held-out set also gives ``consistency_loss`` of each batch's clusters, drawn
    from the same held-out stream; without them (or when the clusters do not divide ``k``) it is absent."""
    from lumimvs.model.loss import consistency_loss
    from lumimvs.render.sampling import SamplingConfig, sample_training_batch

    net = _net(lite)
    cl = SamplingConfig(cluster_size=5, cluster_radius=2.0, max_pair_angle=50.0)
    res = evaluate_model(net, lite, n_batches=3, k=10, sampling=cl)
    rng, vals = heldout_rng(), []
    net.eval()
    with torch.no_grad():
        for _ in range(3):
            b = sample_training_batch(lite, 10, rng, cl)
            h = net(torch.from_numpy(b.lumitexels), torch.from_numpy(b.view_spec)).reshape(2, 5, 2, -1)
            vals.append(float(consistency_loss(h[:, :, 0], h[:, :, 1])))
    assert res["consistency"] == pytest.approx(np.mean(vals), rel=1e-5)
    assert 0 < res["consistency"] < 2
    assert "consistency" not in evaluate_model(net, lite, n_batches=3, k=10)
    assert "consistency" not in evaluate_model(net, lite, n_batches=3, k=12, sampling=cl)
