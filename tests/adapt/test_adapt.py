"""lumimvs.adapt: confident correspondences, the fine-tune, its records and the --adapt command."""

import json

import numpy as np
import pytest
import torch

from lumimvs.adapt import AdaptConfig, adapt
from lumimvs.adapt import pairs as P
from lumimvs.adapt.finetune import PairSet, finetune
from lumimvs.capture.format import load_capture
from lumimvs.capture.simulate import SimulateConfig
from lumimvs.capture.simulate import run as simulate
from lumimvs.cli import main
from lumimvs.errors import LumimvsError
from lumimvs.features.pca import PCA
from lumimvs.features.transform import FeatureConfig, transform_measurements
from lumimvs.features.transform import run as run_features
from lumimvs.io.ply import read_points_ply
from lumimvs.model import load_model, save_model
from lumimvs.mvs.patchmatch import PatchMatchConfig
from lumimvs.pipeline import ReconstructConfig, cams_from_object
from lumimvs.train.trainer import TrainConfig
from lumimvs.train.trainer import run as train

FAST = AdaptConfig(steps=40, eval_every=10, patience=10, heldout_batches=4, generator_k=8, min_points=50, lr=3e-4)


@pytest.fixture(scope="module")
def lite(tmp_path_factory):
    """A small network trained briefly for the lite rig, and an 8-view capture of its patterns."""
    root = tmp_path_factory.mktemp("adapt")
    net = dict(sensitive_widths=(64, 128, 64), insensitive_pre_widths=(64, 64, 8), insensitive_post_widths=(128, 64))
    train(TrainConfig(rig="lightstage-lite", steps_sensitive=0, steps_insensitive=0, steps_joint=300, network=net,
                      eval_batches=2, threads=1, device="cpu"), root / "run", progress=False)
    simulate(SimulateConfig(scene="painted-egg", rig="lightstage-lite", scale=1 / 32, views=8, patterns=("model",),
                            model=str(root / "run" / "model"), supersample=1, file_type="tiff"), root / "cap",
             progress=False)
    return root, root / "run" / "model", root / "cap"


def _gt_pairs(cap_dir, cfg):
    """Confident correspondences of the ground truth (its surface samples, depth maps and masks)."""
    cap = load_capture(cap_dir)
    xyz, _ = read_points_ply(cap_dir / "gt" / "samples.ply")
    V = cap.num_views
    depths = [np.load(cap_dir / "gt" / "views" / f"{v:02d}" / "depth.npy") for v in range(V)]
    masks = [np.load(cap_dir / "gt" / "views" / f"{v:02d}" / "mask.npy") for v in range(V)]
    corr = P.select_confident(xyz, None, depths, masks, cap.rig.camera.K, cams_from_object(cap), cfg)
    held = P.heldout_mask(corr.xyz, cfg.heldout_share, cfg.heldout_cell, cfg.seed)
    meas = P.gather_measurements(cap, corr)
    theta = np.array([cap.theta(v) for v in range(V)])
    rad = cfg.neighbour_radius * corr.footprint
    return cap, corr, [PairSet.build(meas[m], corr.ok[m], theta, corr.xyz[m], rad[m]) for m in (~held, held)]


def test_selection_hand_checked():
    """Three cameras on a plane at z = 100: a point seen by all three is confident; behind an
    occluder in one view (2 left), at a depth edge, or outside the mask, it is not."""
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    cams = []
    for x in (-10.0, 0.0, 10.0):
        T = np.eye(4)
        T[:3, 3] = [-x, 0, 0]
        cams.append(T)
    H, W = 48, 64
    depths = [np.full((H, W), 100.0) for _ in cams]
    masks = [np.ones((H, W), bool) for _ in cams]
    pts = np.array([[0.0, 0, 100], [4.0, 3, 100], [-3.0, -1, 100], [5.0, -5, 100]])
    normals = np.tile([0.0, 0, -1], (4, 1))
    # point 1 (pixel (27, 26) in view 2) is hidden there behind something 5 mm nearer: 2 views left
    depths[2][26:29, 25:28] = 95.0
    # point 2 (pixel (23, 39) in view 0) sits next to a depth step there
    depths[0][22, 40] = 80.0
    # point 3 (pixel (19, 37) in view 1) is outside the mask there
    masks[1][19, 37] = False
    cfg = AdaptConfig(min_views=3, edge_radius=1)
    corr = P.select_confident(pts, normals, depths, masks, K, cams, cfg)
    assert corr.xyz.tolist() == [[0.0, 0, 100]]
    assert corr.ok.tolist() == [[True, True, True]]
    assert corr.cols[0].tolist() == [42, 32, 22] and corr.rows[0].tolist() == [24, 24, 24]
    assert corr.footprint[0] == pytest.approx(1.0)
    # with two views enough, point 1 (seen by views 0 and 1) and 2 and 3 come back
    two = P.select_confident(pts, normals, depths, masks, K, cams, AdaptConfig(min_views=2, edge_radius=1))
    assert len(two.xyz) == 4 and two.views_per_point.tolist() == [3, 2, 2, 2]
    # a normal facing away from the cameras: seen by none
    away = P.select_confident(pts[:1], -normals[:1], depths, masks, K, cams, cfg)
    assert len(away.xyz) == 0


def test_heldout_split_is_by_cells_and_seeded():
    xyz = np.random.default_rng(0).uniform(-50, 50, (5000, 3))
    a = P.heldout_mask(xyz, 0.2, 5.0, 0)
    assert np.array_equal(a, P.heldout_mask(xyz, 0.2, 5.0, 0)) and 0.1 < a.mean() < 0.3
    cells = {tuple(c) for c in np.floor(xyz[a] / 5).astype(int)}
    assert not any(tuple(c) in cells for c in np.floor(xyz[~a] / 5).astype(int))


@pytest.mark.slow
def test_finetune_lowers_the_heldout_loss_resumes_exactly_and_reproduces_features(lite, tmp_path, monkeypatch):
    root, model, cap_dir = lite
    cap, corr, (tr, held) = _gt_pairs(cap_dir, FAST)
    assert len(tr) > 200 and len(held) > 50
    ident = {"test": 1}
    net = load_model(model, rig=cap.rig)
    patterns = net.pattern_matrix().detach().clone()
    res = finetune(net, tr, held, cap.rig, FAST, tmp_path / "a.ckpt", ident, torch.device("cpu"))
    assert res.heldout_best < 0.97 * res.heldout_before, res.history
    assert torch.equal(res.net.pattern_matrix(), patterns)  # the photos are taken: the patterns stay
    # killed after its checkpoint at step 20: the rerun continues exactly
    import lumimvs.adapt.finetune as F

    calls = {"n": 0}
    real = F.sample_training_batch

    def dies(*a, **k):
        calls["n"] += 1
        if calls["n"] == 27:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(F, "sample_training_batch", dies)
    with pytest.raises(KeyboardInterrupt):
        finetune(load_model(model, rig=cap.rig), tr, held, cap.rig, FAST, tmp_path / "b.ckpt", ident, torch.device("cpu"))
    monkeypatch.setattr(F, "sample_training_batch", real)
    again = finetune(load_model(model, rig=cap.rig), tr, held, cap.rig, FAST, tmp_path / "b.ckpt", ident, torch.device("cpu"))
    for k, v in res.net.state_dict().items():
        assert torch.equal(v, again.net.state_dict()[k]), k
    assert again.history == res.history
    with pytest.raises(LumimvsError, match="other inputs or settings"):
        finetune(load_model(model, rig=cap.rig), tr, held, cap.rig, FAST, tmp_path / "b.ckpt", {"test": 2}, torch.device("cpu"))
    # the saved adapted weights give the adapted method's features, bit for bit
    base = load_model(model)
    card = {"rig_fingerprint": base.card["rig_fingerprint"], "adaptation": {"base_model": {
        "weights_sha256": base.card["weights_sha256"]}}}
    save_model(res.net, tmp_path / "adapted", card)
    fdir = run_features(FeatureConfig(method="adapted-features", model=str(tmp_path / "adapted"), device="cpu",
                                      measurement_blur=0.0), cap_dir, tmp_path / "rec", progress=False)
    doc = json.loads((fdir / "config.json").read_text())
    assert doc["made_from"]["model_sha256"] == load_model(tmp_path / "adapted").card["weights_sha256"]
    v = 3
    mask = np.load(cap_dir / "gt" / "views" / f"{v:02d}" / "mask.npy")
    again_net = load_model(tmp_path / "adapted", rig=cap.rig)
    th = cap.theta(v)
    f = transform_measurements(again_net, cap.measurements(v, "model")[mask], np.array([np.cos(th), np.sin(th)]),
                               16384, torch.device("cpu"))
    pca = json.loads((fdir / "pca.json").read_text())
    pca = PCA(np.array(pca["mean"]), np.array(pca["components"]), np.array(pca["explained_variance"]), pca["total_variance"])
    np.testing.assert_allclose(np.load(fdir / f"{v:02d}.npy")[mask], pca.transform(f), rtol=0, atol=1e-6)
    # the adapted method refuses a model that is not adapted (its card names no base weights)
    with pytest.raises(LumimvsError, match="not an adapted model"):
        run_features(FeatureConfig(method="adapted-features", model=str(model)), cap_dir, tmp_path / "r2", progress=False)


@pytest.mark.slow
def test_too_few_points_warns_and_keeps_the_unadapted_features(lite, tmp_path, capsys):
    root, model, cap_dir = lite
    rec = tmp_path / "rec"
    args = ["reconstruct", str(cap_dir), "--out", str(rec), "--model", str(model), "--device", "cpu",
            "--window-radius", "3", "--iterations", "3"]
    capsys.readouterr()
    code = main(args + ["--adapt"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "warning:" in out.err and "too few confident points" in out.err
    assert out.out.strip().endswith(f"wrote {rec / 'points.ply'} (0 s of adaptation)") or "points.ply" in out.out
    summary = json.loads((rec / "adapt" / "adapt.json").read_text())
    assert summary["final_round"] is None and summary["points"] == str(rec / "points.ply")
    assert not (rec / "adapt" / "round_1" / "model").exists() and not (rec / "adapt" / "points.ply").exists()
    before = (rec / "features" / "00.npy").read_bytes()
    # a rerun skips the finished round and says the same; the unadapted features are untouched
    assert main(args + ["--adapt", "2"]) == 0
    assert "too few confident points" in capsys.readouterr().err
    assert (rec / "features" / "00.npy").read_bytes() == before
    # other adaptation settings on the same folder are refused, naming the file
    with pytest.raises(LumimvsError, match=r"adapt/config.json: made with other settings \(min_views"):
        adapt(cap_dir, rec, ReconstructConfig(features=FeatureConfig(model=str(model), device="cpu"),
                                              patchmatch=PatchMatchConfig(window_radius=3, num_iterations=3)),
              AdaptConfig(min_views=4), progress=False)
    assert main(args + ["--method", "fullon", "--adapt"]) == 2


@pytest.mark.slow
def test_pairs_read_the_measurements_the_features_were_made_from(lite):
    from lumimvs.adapt.pairs import gather_measurements
    from lumimvs.features.smoothing import masked_gaussian
    from lumimvs.features.transform import view_mask

    root, model, cap_dir = lite
    cap, corr, _ = _gt_pairs(cap_dir, FAST)
    got = gather_measurements(cap, corr, blur=1.0)
    for v in (0, 2):
        idx = np.flatnonzero(corr.ok[:, v])
        want = masked_gaussian(cap.measurements(v, "model"), view_mask(cap, v), 1.0)[corr.rows[idx, v], corr.cols[idx, v]]
        np.testing.assert_array_equal(got[idx, v], want)
    assert not np.array_equal(got, gather_measurements(cap, corr))


@pytest.mark.slow
def test_a_round_is_kept_only_with_more_confident_points(lite, tmp_path, monkeypatch):
    """The round's fine-tune and reconstruction run; whether it is the result follows the count of
    confident points of its reconstruction against the one it adapted to (forced both ways here)."""
    import lumimvs.adapt.run as R

    root, model, cap_dir = lite
    rec = tmp_path / "rec"
    recon = ReconstructConfig(features=FeatureConfig(model=str(model), device="cpu", measurement_blur=0.0),
                              patchmatch=PatchMatchConfig(window_radius=3, num_iterations=3))
    cfg = AdaptConfig(steps=20, eval_every=10, patience=10, heldout_batches=2, generator_k=8, min_improvement=0.0,
                      lr=3e-4)
    # the lite network is too weak to fuse confident points: the round trains on the ground truth's
    _, corr, (tr, held) = _gt_pairs(cap_dir, cfg)
    counts = {"confident": len(corr.xyz), "train": len(tr), "heldout": len(held)}
    monkeypatch.setattr(R, "_round_pairs", lambda capture, src, c, progress: (tr, held, dict(counts)))
    seen = {}

    def fewer(capture, src, c):
        seen["src"] = src
        return 0

    monkeypatch.setattr(R, "confident_points", fewer)
    res = adapt(cap_dir, rec, recon, cfg, progress=False)
    record = json.loads((rec / "adapt" / "round_1" / "round.json").read_text())
    assert seen["src"] == rec / "adapt" / "round_1"
    assert record["adapted"] is False and record["confident_after"] == 0
    assert f"(0 against {len(corr.xyz)})" in record["reason"]
    assert res.points == rec / "points.ply" and not (rec / "adapt" / "points.ply").exists()
    assert any("unadapted features are kept" in w for w in res.warnings)
    assert (rec / "adapt" / "round_1" / "model" / "model.json").exists()  # kept for inspection, not used
    # the same round judged again with more confident points: its weights and reconstruction are reused
    (rec / "adapt" / "round_1" / "round.json").unlink()
    monkeypatch.setattr(R, "confident_points", lambda capture, src, c: 10 ** 9)
    res = adapt(cap_dir, rec, recon, cfg, progress=False)
    assert res.points == rec / "adapt" / "points.ply"
    assert res.points.read_bytes() == (rec / "adapt" / "round_1" / "points.ply").read_bytes()
    summary = json.loads((rec / "adapt" / "adapt.json").read_text())
    assert summary["final_round"] == 1 and summary["rounds"][0]["confident_after"] == 10 ** 9
