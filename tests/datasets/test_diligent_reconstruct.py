"""``lumimvs diligent reconstruct | evaluate`` at tiny sizes: features, depth range, MVS, metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lumimvs.cli import main
from lumimvs.datasets import diligent_train as dtrain
from lumimvs.datasets import reconstruct as drec
from lumimvs.datasets.diligent_mv import open_object
from lumimvs.datasets.measurements import raw_olat_features
from lumimvs.evaluate.geometry import sample_mesh_surface
from lumimvs.io.ply import read_points_ply, write_points_ply
from lumimvs.model.network import load_model
from lumimvs.sources import Source

SMALL_NET = {"sensitive_widths": [32, 32], "insensitive_pre_widths": [32, 8], "insensitive_post_widths": [32]}


@pytest.fixture
def root(egg_root):
    return egg_root


def test_object_sphere_from_masks(root):
    obj = open_object(root, "egg")
    masks = [obj.mask(v) for v in range(obj.num_views)]
    c, r = drec.object_sphere(obj, masks)
    mesh = obj.mesh()
    centre = mesh.bounds.mean(0)
    assert np.linalg.norm(c - centre) < 3.0                         # mm, from the masks alone
    assert np.linalg.norm(mesh.vertices - c, axis=1).max() < r < 1.6 * np.linalg.norm(mesh.vertices - c, axis=1).max()
    lo, hi = drec.depth_range(obj, masks)
    for v in range(obj.num_views):
        z = mesh.vertices @ obj.views[v].R[2] + obj.views[v].t[2]
        assert lo < z.min() and z.max() < hi


def test_an_object_is_a_source_of_the_shared_driver(root):
    """``DiligentSource`` implements ``lumimvs.sources.Source``: ``pipeline.reconstruct_source`` runs it."""
    obj = open_object(root, "egg")
    src = drec.DiligentSource(obj, drec.DiligentReconstructConfig(method="mean-photo"))
    assert isinstance(src, Source) and src.num_views == 12
    assert len(src.cams_from_object()) == 12 and src.intrinsics().shape == (3, 3)
    pm = src.patchmatch_config(drec.PatchMatchConfig())
    assert pm.mean_sigma == 0.0 and (pm.depth_min, pm.depth_max) == drec.depth_range(obj, src.masks)


def test_features_per_channel_with_brightness_match(root, tmp_path):
    cfg = dtrain.DiligentTrainConfig(root=str(root), object="egg", lights=12, steps_sensitive=0, steps_insensitive=0,
                                     steps_joint=2, k=6, network=SMALL_NET, eval_batches=2, threads=1)
    torch.set_num_threads(1)
    dtrain.run(cfg, tmp_path / "run", progress=False)
    net = load_model(tmp_path / "run")
    lights = np.array(net.card["diligent"]["lights"])
    obj = open_object(root, "egg")
    masks = [obj.mask(v) for v in range(obj.num_views)]
    rc = drec.DiligentReconstructConfig(model=str(tmp_path / "run"), device="cpu")
    per_view, pca, info = raw_olat_features(rc, obj, masks, progress=False)
    assert len(per_view) == 12 and per_view[3].shape == (masks[3].sum(), 4)
    # the scale: the model's training median over the photos' median (views 0, 3, 6, 9)
    meds = [np.median(obj.photos(v, lights).mean(0)[masks[v]]) for v in range(0, 12, 3)]
    assert info["brightness_scale"] == pytest.approx(net.card["diligent"]["input_median"] / np.median(meds), rel=1e-5)
    # one pixel by hand: per colour channel, the view's [cos, sin], concatenated, then the PCA
    v, j = 5, 17
    ys, xs = np.nonzero(masks[v])
    ph = obj.photos(v, lights)[:, ys[j], xs[j], :] * info["brightness_scale"]      # (12, 3)
    theta = obj.view_angles()[0][v]
    with torch.no_grad():
        x = torch.tensor(ph.T, dtype=torch.float32)
        f = net.features_from_measurements(x, x, torch.tensor([np.cos(theta), np.sin(theta)], dtype=torch.float32))
    want = pca.transform(f.reshape(1, -1).numpy().astype(np.float64))[0]
    np.testing.assert_allclose(per_view[v][j], want, rtol=1e-4, atol=1e-5)


@pytest.mark.slow
def test_mean_photo_reconstruct_and_evaluate(root, tmp_path, capsys):
    rec = tmp_path / "rec"
    args = ["diligent", "reconstruct", "--root", str(root), "--object", "egg", "--out", str(rec),
            "--method", "mean-photo", "--window-radius", "3", "--iterations", "3", "--source-views", "2",
            "--min-pixels", "3", "--quiet"]
    assert main(args) == 0
    doc = json.loads((rec / "reconstruct.json").read_text())
    assert doc["points"] > 50 and doc["method"] == "mean-photo"
    feats = np.load(rec / "features" / "00.npy")
    assert feats.shape == (54, 64, 1)
    assert main(["diligent", "evaluate", "--root", str(root), "--object", "egg", "--points", str(rec),
                 "--tau", "2", "--tau", "5"]) == 0
    m = json.loads((rec / "metrics.json").read_text())
    # 2.7 mm pixels, 12 views 30 degrees apart, a textured object: the points lie on the surface
    assert m["accuracy"][0] > 0.8 and m["accuracy"][1] >= m["accuracy"][0] and m["completeness"][1] > 0.3
    assert main(args) == 2                                          # finished: refuses without --overwrite
    assert "--overwrite" in capsys.readouterr().err


def test_evaluate_known_answers(root, tmp_path):
    obj = open_object(root, "egg")
    mesh = obj.mesh()
    pts, nrm = sample_mesh_surface(mesh.vertices, mesh.faces, 0.5, seed=4)
    write_points_ply(tmp_path / "gt.ply", pts)
    m = drec.evaluate(tmp_path / "gt.ply", root, "egg", taus=[1.0], spacing=0.5)
    assert m["accuracy"][0] == pytest.approx(1.0) and m["completeness"][0] > 0.99
    # the same points 3 mm out along the (convex) surface's normals: none within 1 mm, all within 5 mm
    write_points_ply(tmp_path / "off.ply", pts + 3.0 * nrm)
    m = drec.evaluate(tmp_path / "off.ply", root, "egg", taus=[1.0, 5.0], spacing=0.5)
    assert m["accuracy"][0] < 0.01 and m["accuracy"][1] > 0.99 and m["completeness"][0] < 0.01
    # half the object (x > centre): accuracy stays, completeness about halves
    xyz, _ = read_points_ply(tmp_path / "gt.ply")
    half = xyz[xyz[:, 0] > mesh.bounds.mean(0)[0]]
    write_points_ply(tmp_path / "half.ply", half)
    m = drec.evaluate(tmp_path / "half.ply", root, "egg", taus=[1.0], spacing=0.5)
    assert m["accuracy"][0] == pytest.approx(1.0) and 0.35 < m["completeness"][0] < 0.65


def test_features_of_another_object_folder_or_model_are_refused(root, tmp_path, capsys):
    """``features/`` is reused only if made from the same object files, model weights and settings."""
    import os
    import shutil

    data = tmp_path / "data"
    shutil.copytree(root, data)                                    # times kept: the same object
    rec = tmp_path / "rec"
    quick = drec.DiligentReconstructConfig(method="mean-photo", device="cpu",
                                           patchmatch=drec.PatchMatchConfig(window_radius=1, num_iterations=1,
                                                                            num_source_views=2, top_k_views=1))
    try:
        drec.reconstruct(quick, data, "egg", rec, progress=False)
    except drec.LumimvsError as e:
        assert "fusion produced no points" in str(e)
    (rec / "reconstruct.json").unlink(missing_ok=True)             # as if killed before the end
    record = rec / "features" / "config.json"
    doc = json.loads(record.read_text())
    assert doc["config"] == {"method": "mean-photo", "pca_components": None, "match_brightness": None}
    before = (rec / "features" / "00.npy").read_bytes()
    photo = data / "mvpmsData" / "eggPNG" / "view_04" / "017.png"
    st = photo.stat()
    os.utime(photo, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a photo re-taken
    with pytest.raises(drec.LumimvsError, match=r"features/config.json: made from other inputs .*object.*files"):
        drec.reconstruct(quick, data, "egg", rec, progress=False)
    assert (rec / "features" / "00.npy").read_bytes() == before
    # a model's features are not the mean photo's: the model is looked at before anything is reused
    with pytest.raises(drec.LumimvsError, match="needs a model"):
        drec.reconstruct(drec.DiligentReconstructConfig(method="features"), data, "egg", rec, progress=False)
    doc.pop("made_from")                                           # as an older lumimvs wrote it
    record.write_text(json.dumps(doc))
    os.utime(photo, ns=(st.st_atime_ns, st.st_mtime_ns))
    capsys.readouterr()
    assert main(["diligent", "reconstruct", "--root", str(data), "--object", "egg", "--out", str(rec),
                 "--method", "mean-photo", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "older lumimvs" in err and "Traceback" not in err
