import json

import numpy as np
import pytest
import torch
from helpers import SMALL_CAPTURE

from lumimvs.capture.format import load_capture
from lumimvs.capture.simulate import SimulateConfig
from lumimvs.capture.simulate import run as simulate
from lumimvs.errors import LumimvsError
from lumimvs.features.transform import FeatureConfig, estimate_mask, feature_view, otsu_threshold, run
from lumimvs.model import FeatureNet, NetworkConfig, load_model, save_model
from lumimvs.rig import get_preset


@pytest.fixture(scope="module")
def model_capture(tmp_path_factory):
    root = tmp_path_factory.mktemp("feat")
    rig = get_preset("lightstage-lite")
    torch.manual_seed(0)
    save_model(FeatureNet(NetworkConfig(n_leds=rig.n_leds)), root / "model", {"rig_fingerprint": rig.fingerprint()})
    cap = simulate(SimulateConfig(scene="painted-egg", patterns=("model", "fullon", "faces"), model=str(root / "model"),
                                  **{**SMALL_CAPTURE, "views": 3}), root / "cap", progress=False)
    return root, cap


def test_features_equal_the_network_on_rebuilt_measurements(model_capture):
    root, cap_dir = model_capture
    fdir = run(FeatureConfig(model=str(root / "model"), pca_components=4, measurement_blur=0.0), cap_dir, root / "rec",
               progress=False)  # unsmoothed, as the independent path below reads them
    cap = load_capture(cap_dir)
    net = load_model(root / "model")
    pca = json.loads((fdir / "pca.json").read_text())
    mean, comps = np.array(pca["mean"]), np.array(pca["components"])
    v = 2
    fmap = np.load(fdir / f"{v:02d}.npy")
    mask = cap.mask(v)
    assert fmap.shape == (94, 128, 4) and fmap.dtype == np.float32
    assert np.all(fmap[~mask] == 0) and np.abs(fmap[mask]).max() > 0
    # independent path: the network on the capture's measurements, per channel, then the PCA
    meas = torch.as_tensor(cap.measurements(v, "model")[mask])            # (N, 3, 8)
    th = cap.theta(v)
    with torch.no_grad():
        view = torch.tensor([np.cos(th), np.sin(th)], dtype=torch.float32)
        f = net.features_from_measurements(meas[..., :3], meas[..., 3:], view)   # 3 sensitive + 5 insensitive
    expected = (f.reshape(len(f), -1).numpy() - mean) @ comps.T            # 48-d -> 4
    np.testing.assert_allclose(fmap[mask], expected, atol=1e-4 * np.abs(expected).max())
    assert (fdir.parent / "masks" / "02.png").exists() and (fdir / "02.png").exists()
    assert json.loads((fdir / "config.json").read_text())["channels"] == 4


def test_baselines_and_rerun_skips(model_capture):
    root, cap_dir = model_capture
    for method, channels in (("fullon", 1), ("albedo-normal", 4)):
        fdir = run(FeatureConfig(method=method), cap_dir, root / method, progress=False)
        assert np.load(fdir / "00.npy").shape == (94, 128, channels)
    # albedo (3) + normal (3), reduced by the PCA to 4 channels: the PCA of the 6-channel maps
    raw = run(FeatureConfig(method="albedo-normal", pca_components=6), cap_dir, root / "an6", progress=False)
    six = np.load(raw / "00.npy")
    assert six.shape[2] == 6 and not (raw / "pca.json").exists()
    doc = json.loads((fdir / "pca.json").read_text())
    mask = six.any(axis=2)
    np.testing.assert_allclose(np.load(fdir / "00.npy")[mask], (six[mask] - doc["mean"]) @ np.array(doc["components"]).T,
                               atol=1e-4)
    mtime = (fdir / "00.npy").stat().st_mtime_ns
    run(FeatureConfig(method="albedo-normal"), cap_dir, root / "albedo-normal", progress=False)
    assert (fdir / "00.npy").stat().st_mtime_ns == mtime


def test_errors(model_capture, tmp_path):
    root, cap_dir = model_capture
    # no model given: the shipped one, which is not for this (lite) rig, or a clear "none shipped"
    with pytest.raises(LumimvsError, match="default model|rig"):
        run(FeatureConfig(), cap_dir, tmp_path / "x", progress=False)
    with pytest.raises(LumimvsError, match="unknown method"):
        run(FeatureConfig(method="sift"), cap_dir, tmp_path / "y", progress=False)
    other = get_preset("lightstage-paper")
    save_model(FeatureNet(NetworkConfig(n_leds=other.n_leds)), tmp_path / "m2", {"rig_fingerprint": other.fingerprint()})
    with pytest.raises(LumimvsError, match="rig"):
        run(FeatureConfig(model=str(tmp_path / "m2")), cap_dir, tmp_path / "z", progress=False)


def test_mask_estimation_without_capture_masks(rng):
    # a bright disc on a dark, noisy background
    yy, xx = np.mgrid[0:60, 0:80]
    disc = (yy - 30) ** 2 + (xx - 40) ** 2 < 15**2
    photos = np.where(disc, 0.5, 0.001)[None, ..., None] * rng.uniform(0.5, 1.5, (3, 60, 80, 3))
    assert np.mean(estimate_mask(photos) == disc) > 0.99
    assert 0.3 < otsu_threshold(np.concatenate([rng.normal(0, 0.05, 1000), rng.normal(1, 0.05, 1000)])) < 0.7


def test_cli(model_capture, tmp_path, capsys):
    from lumimvs.cli import main

    root, cap_dir = model_capture
    assert main(["features", str(cap_dir), "--out", str(tmp_path / "rec"), "--method", "fullon"]) == 0
    assert (tmp_path / "rec" / "features" / "00.npy").exists()
    assert main(["features", str(tmp_path / "nothing"), "--out", str(tmp_path / "rec2")]) == 2
    assert "capture.json" in capsys.readouterr().err


def test_a_capture_or_features_of_other_model_weights_are_refused(model_capture, tmp_path):
    """A retrained model keeps its folder name: the weights checksum tells its photos and features apart."""
    import shutil

    root, cap_dir = model_capture
    model = tmp_path / "model"
    shutil.copytree(root / "model", model)
    cap = tmp_path / "cap"
    shutil.copytree(cap_dir, cap)
    doc = json.loads((cap / "capture.json").read_text())
    doc["pattern_sets"][0]["meta"]["model"] = doc["simulation"]["config"]["model"] = str(model)
    (cap / "capture.json").write_text(json.dumps(doc))
    fdir = run(FeatureConfig(model=str(model), pca_components=4), cap, tmp_path / "rec", progress=False)
    assert json.loads((fdir / "config.json").read_text())["model_sha256"] == load_model(model).card["weights_sha256"]

    torch.manual_seed(1)  # "retrain": other weights in the same folder
    rig = get_preset("lightstage-lite")
    save_model(FeatureNet(NetworkConfig(n_leds=rig.n_leds)), model, {"rig_fingerprint": rig.fingerprint()}, overwrite=True)
    with pytest.raises(LumimvsError, match="patterns of the model with weights"):
        run(FeatureConfig(model=str(model), pca_components=4), cap, tmp_path / "rec", progress=False)
    with pytest.raises(LumimvsError, match="capture.json.*other settings.*model weights"):
        simulate(SimulateConfig(scene="painted-egg", patterns=("model", "fullon", "faces"), model=str(model),
                                **{**SMALL_CAPTURE, "views": 3}), cap, progress=False)
    # photos re-taken with the new weights: the old features are then the stale part
    doc["pattern_sets"][0]["meta"]["weights_sha256"] = load_model(model).card["weights_sha256"]
    (cap / "capture.json").write_text(json.dumps(doc))
    with pytest.raises(LumimvsError, match="made from other inputs.*the model weights"):
        run(FeatureConfig(model=str(model), pca_components=4), cap, tmp_path / "rec", progress=False)


def _feature_bytes(rec):
    return {str(p.relative_to(rec)): p.read_bytes() for p in sorted(rec.rglob("*")) if p.is_file()}


def _failing_view(fail, ran):
    """``feature_view`` that raises for view ``fail`` and records the views it ran."""
    def task(*args):
        ran.append(args[3])
        if args[3] == fail:
            raise OSError("view lost")
        return feature_view(*args)
    return task


def test_per_view_tasks_resume_after_a_failed_view_and_leave_no_scratch(model_capture, tmp_path, monkeypatch):
    """Each view's network runs as a task writing ``features/partial/NN.npz``: a view that fails costs
    only itself, a rerun keeps the others' files, and the end result is the one of a clean run."""
    import lumimvs.features.transform as transform

    root, cap_dir = model_capture
    cfg = FeatureConfig(model=str(root / "model"), measurement_noise=0.05, seed=2)  # noise: views chained
    clean = tmp_path / "clean"
    run(cfg, cap_dir, clean, progress=False)
    assert not (clean / "features" / "partial").exists()
    rec, ran = tmp_path / "rec", []
    monkeypatch.setattr(transform, "feature_view", _failing_view(2, ran))
    with pytest.raises(OSError, match="view lost"):
        run(cfg, cap_dir, rec, progress=False)
    assert sorted(p.name for p in (rec / "features" / "partial").glob("*.npz")) == ["00.npz", "01.npz"]
    assert not (rec / "features" / "config.json").exists() and not (rec / "features" / "00.npy").exists()
    ran.clear()
    monkeypatch.setattr(transform, "feature_view", _failing_view(None, ran))
    run(cfg, cap_dir, rec, progress=False)
    assert ran == [2]                                              # the finished views were not redone
    assert _feature_bytes(rec) == _feature_bytes(clean)           # config.json included; partial/ gone


def test_scratch_of_other_settings_is_not_reused(model_capture, tmp_path, monkeypatch):
    import lumimvs.features.transform as transform

    root, cap_dir = model_capture
    a, b = (FeatureConfig(model=str(root / "model"), measurement_noise=0.05, seed=s) for s in (2, 3))
    rec, ran = tmp_path / "rec", []
    monkeypatch.setattr(transform, "feature_view", _failing_view(2, ran))
    with pytest.raises(OSError, match="view lost"):
        run(a, cap_dir, rec, progress=False)
    monkeypatch.undo()
    run(b, cap_dir, rec, progress=False)
    run(b, cap_dir, tmp_path / "clean", progress=False)
    assert _feature_bytes(rec) == _feature_bytes(tmp_path / "clean")


def test_auto_measurement_blur_is_the_explicit_blur_it_found(model_capture, tmp_path, monkeypatch):
    import lumimvs.features.smoothing as smoothing

    root, cap_dir = model_capture
    model = str(root / "model")
    explicit = {s: np.load(run(FeatureConfig(model=model, measurement_blur=s), cap_dir, tmp_path / f"b{s}",
                               progress=False) / "01.npy") for s in (0.0, 1.0)}
    for threshold, sigma in ((1e9, 0.0), (0.0, 1.0)):  # never noisy enough / always
        monkeypatch.setattr(smoothing, "AUTO_BLUR_NOISE", threshold)
        fdir = run(FeatureConfig(model=model, measurement_blur="auto"), cap_dir, tmp_path / f"auto{sigma}", progress=False)
        doc = json.loads((fdir / "config.json").read_text())
        assert doc["config"]["measurement_blur"] == "auto" and doc["measurement_blur"]["sigma"] == sigma
        assert doc["measurement_blur"]["views"] == [0, 1] and 0 < doc["measurement_blur"]["noise"] < 1
        np.testing.assert_array_equal(np.load(fdir / "01.npy"), explicit[sigma])
    assert not np.array_equal(explicit[0.0], explicit[1.0])
    fdir = run(FeatureConfig(method="fullon", measurement_blur="auto"), cap_dir, tmp_path / "fullon", progress=False)
    assert "measurement_blur" not in json.loads((fdir / "config.json").read_text())  # no measurements to smooth
    with pytest.raises(LumimvsError, match="neither a number of pixels nor 'auto'"):
        FeatureConfig(measurement_blur="1px").validate()


@pytest.mark.parametrize("text,want", [("auto", "auto"), (" AUTO", "auto"), ("1.5", 1.5), ("0", 0.0),
                                       ("nan", None), ("-1", None), ("1px", None)])
def test_measurement_blur_option(text, want):
    import click

    from lumimvs.features.commands import MEASUREMENT_BLUR

    if want is None:
        with pytest.raises(click.BadParameter):
            MEASUREMENT_BLUR.convert(text, None, None)
    else:
        assert MEASUREMENT_BLUR.convert(text, None, None) == want


def test_a_moved_model_folder_is_the_same_model(model_capture, tmp_path):
    """The maps record the weights by digest: the same weights in another folder reuse them, other
    weights under the old folder's name do not (adapted models: their photos' patterns stay)."""
    import lumimvs.adapt  # noqa: F401 (registers adapted-features)

    root, cap_dir = model_capture
    base = load_model(root / "model")
    card = {"rig_fingerprint": base.card["rig_fingerprint"],
            "adaptation": {"base_model": {"weights_sha256": base.card["weights_sha256"]}}}

    def adapted(shift, folder):
        net = load_model(root / "model")
        with torch.no_grad():
            net.sensitive_mlp[0].bias.add_(shift)
        save_model(net, folder, card, overwrite=True)
        return FeatureConfig(method="adapted-features", model=str(folder))

    model, moved = tmp_path / "model", tmp_path / "elsewhere"
    fdir = run(adapted(0.1, model), cap_dir, tmp_path / "rec", progress=False)
    before = (fdir / "config.json").read_bytes()
    model.rename(moved)
    assert run(FeatureConfig(method="adapted-features", model=str(moved)), cap_dir, tmp_path / "rec",
               progress=False) == fdir
    assert (fdir / "config.json").read_bytes() == before  # reused, not redone
    with pytest.raises(LumimvsError, match="made from other inputs"):
        run(adapted(0.2, model), cap_dir, tmp_path / "rec", progress=False)
