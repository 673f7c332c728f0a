"""The pattern layer, the pos/neg split, the rebuild from photos, and the export for acquisition."""

import json

import numpy as np
import png
import pytest
import torch

from lumimvs.errors import LumimvsError
from lumimvs.model.patterns import (
    PatternLayer,
    export_patterns,
    load_exported_patterns,
    multiplicative_noise,
    rebuild_measurements,
    split_patterns,
)
from lumimvs.rig.layout import BoxLayout


@pytest.fixture
def layout():
    return BoxLayout(4, 40.0, (368.0, 368.0, 357.0))  # 96 LEDs, cross picture 16 x 12


def test_rows_are_normalised():
    layer = PatternLayer(96, 8)
    with torch.no_grad():
        layer.weight.mul_(torch.rand(8, 1) * 10 + 0.1)  # arbitrary row scales
    wn = layer.normalized_weight()
    assert torch.allclose(wn.norm(dim=1), torch.ones(8), atol=1e-6)
    layer.eval()
    c = torch.rand(5, 96)
    assert torch.allclose(layer(c), c @ wn.T, atol=1e-6)
    # a row's scale does not change what it measures
    before = layer(c)
    with torch.no_grad():
        layer.weight[3] *= 7.0
    assert torch.allclose(layer(c), before, atol=1e-5)
    with pytest.raises(ValueError):
        layer(torch.rand(5, 95))


def test_noise_only_in_training_mode_with_mean_1_and_std_sigma():
    sigma = 0.05
    layer = PatternLayer(96, 8, noise_sigma=sigma, generator=torch.Generator().manual_seed(0))
    c = torch.rand(20000, 96, dtype=torch.float64)
    layer.double()
    layer.eval()
    clean = layer(c)
    assert torch.equal(layer(c), clean)  # evaluation mode is deterministic and noise-free
    layer.train()
    ratio = (layer(c) / clean).flatten()
    n = ratio.numel()
    assert abs(ratio.mean().item() - 1.0) < 5 * sigma / n**0.5
    assert ratio.std().item() == pytest.approx(sigma, rel=0.02)
    assert not torch.equal(layer(c), layer(c))  # fresh noise every call


def test_noise_is_reproducible_with_a_generator():
    x = torch.rand(10, 8)
    a = multiplicative_noise(x, 0.01, torch.Generator().manual_seed(3))
    b = multiplicative_noise(x, 0.01, torch.Generator().manual_seed(3))
    assert torch.equal(a, b) and not torch.equal(a, x)
    assert multiplicative_noise(x, 0.0) is x


def test_split_gives_unit_range_parts_that_rebuild_the_measurement():
    g = np.random.default_rng(0)
    W = g.normal(size=(8, 96))
    W /= np.linalg.norm(W, axis=1, keepdims=True)
    pos, neg, sp, sn = split_patterns(W)
    assert pos.min() >= 0 and neg.min() >= 0
    np.testing.assert_allclose(pos.max(axis=1), 1.0)
    np.testing.assert_allclose(neg.max(axis=1), 1.0)
    np.testing.assert_allclose(sp, np.maximum(W, 0).max(axis=1))
    np.testing.assert_allclose(sp[:, None] * pos - sn[:, None] * neg, W, atol=1e-15)
    # "photograph" with a lumitexel and rebuild
    c = g.uniform(size=(3, 96))
    got = rebuild_measurements(c @ pos.T, c @ neg.T, sp, sn)
    np.testing.assert_allclose(got, c @ W.T, atol=1e-12)
    # photos in camera units: B = radiometric_scale * pixel
    np.testing.assert_allclose(rebuild_measurements(c @ pos.T / 2.5, c @ neg.T / 2.5, sp, sn, radiometric_scale=2.5),
                               c @ W.T, atol=1e-12)


def test_row_without_negative_part():
    W = np.array([[0.6, 0.8, 0.0], [-0.6, 0.0, -0.8], [0.6, -0.8, 0.0]])
    pos, neg, sp, sn = split_patterns(W)
    assert sn[0] == 0 and np.all(neg[0] == 0) and np.all(np.isfinite(neg))
    assert sp[1] == 0 and np.all(pos[1] == 0)
    c = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(rebuild_measurements(pos @ c, neg @ c, sp, sn), W @ c, atol=1e-12)


def test_rebuild_broadcasts_over_images_numpy_and_torch():
    sp, sn = np.array([1.0, 0.5]), np.array([0.25, 0.0])
    bp, bn = np.random.rand(4, 5, 2), np.random.rand(4, 5, 2)
    expect = sp * bp - sn * bn
    np.testing.assert_allclose(rebuild_measurements(bp, bn, sp, sn), expect)
    got = rebuild_measurements(torch.from_numpy(bp), torch.from_numpy(bn), sp, sn)
    assert isinstance(got, torch.Tensor)
    np.testing.assert_allclose(got.numpy(), expect)
    u16 = (bp * 1000).astype(np.uint16)  # integer photos are promoted to float
    assert rebuild_measurements(u16, u16, sp, sn).dtype == np.float32
    with pytest.raises(ValueError):
        rebuild_measurements(bp, bn, sp[:1], sn[:1])


def _read_png(path):
    w, h, rows, info = png.Reader(filename=str(path)).read()
    assert info["bitdepth"] == 16 and info["greyscale"]
    return np.vstack([np.asarray(r, dtype=np.uint16) for r in rows]).reshape(h, w)


def test_export_photographed_rebuilds_network_measurement(tmp_path, layout):
    torch.manual_seed(0)
    layer = PatternLayer(layout.n_leds, 8)
    layer.eval()
    W = layer.normalized_weight().detach()
    out = tmp_path / "patterns"
    export_patterns(W, layout, out)
    doc = json.loads((out / "patterns.json").read_text())
    assert doc["n_patterns"] == 8 and doc["n_leds"] == 96 and "formula" in doc
    assert [e["file"] for e in doc["capture_order"]][:2] == ["pattern_00_pos.png", "pattern_00_neg.png"]

    Wp, Wn, sp, sn = load_exported_patterns(out)
    assert Wp.shape == Wn.shape == (8, 96) and Wp.dtype == np.float32
    assert Wp.min() >= 0 and Wp.max() <= 1 and Wn.min() >= 0 and Wn.max() <= 1

    c = torch.rand(10, 96, dtype=torch.float64)
    c /= c.sum(dim=1, keepdim=True)  # lumitexels normalised like DESIGN.md: full-on measures ~1
    want = layer(c.float()).detach().double().numpy()  # the network's measurement (float32)
    B_pos, B_neg = c.numpy() @ Wp.T.astype(np.float64), c.numpy() @ Wn.T.astype(np.float64)
    np.testing.assert_allclose(rebuild_measurements(B_pos, B_neg, sp, sn), want, atol=1e-5, rtol=0)

    mask = layout.valid_mask()
    Qp, Qn = [], []
    for i in range(8):
        for sign, vec, Q in (("pos", Wp[i], Qp), ("neg", Wn[i], Qn)):
            assert np.array_equal(np.load(out / f"pattern_{i:02d}_{sign}.npy"), vec)
            img = _read_png(out / f"pattern_{i:02d}_{sign}.png")
            assert img.shape == layout.image_shape
            # the PNG holds exactly the 16-bit quantised LED values, zeros where there is no LED
            q = np.round(vec.astype(np.float64) * 65535).astype(np.uint16)
            assert np.array_equal(layout.from_image(img), q)
            assert np.all(img[~mask] == 0)
            # read back through the cross layout it is the per-LED vector, to quantisation
            np.testing.assert_allclose(layout.from_image(img) / 65535.0, vec, atol=0.5 / 65535 + 1e-9)
            Q.append(layout.from_image(img) / 65535.0)
    # photographed with the 16-bit pictures themselves, the rebuild is still within 1e-5
    got = rebuild_measurements(c.numpy() @ np.array(Qp).T, c.numpy() @ np.array(Qn).T, sp, sn)
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)


def test_export_refuses_existing_output(tmp_path, layout):
    W = torch.nn.functional.normalize(torch.randn(2, 96), dim=1)
    export_patterns(W, layout, tmp_path)
    with pytest.raises(LumimvsError, match="exists"):
        export_patterns(W, layout, tmp_path)
    export_patterns(-W, layout, tmp_path, overwrite=True)
    Wp, _, _, _ = load_exported_patterns(tmp_path)
    np.testing.assert_allclose(Wp, split_patterns(-W)[0], atol=1e-7)
    # refused before writing anything
    other = tmp_path / "other"
    other.mkdir()
    (other / "patterns.json").write_text("{}")
    with pytest.raises(LumimvsError):
        export_patterns(W, layout, other)
    assert sorted(p.name for p in other.iterdir()) == ["patterns.json"]


def test_export_checks_led_count(tmp_path, layout):
    with pytest.raises(ValueError):
        export_patterns(np.ones((2, 95)), layout, tmp_path)


def test_loader_names_missing_or_bad_file(tmp_path, layout):
    W = torch.nn.functional.normalize(torch.randn(3, 96), dim=1)
    export_patterns(W, layout, tmp_path)
    (tmp_path / "pattern_01_neg.npy").unlink()
    with pytest.raises(LumimvsError, match="pattern_01_neg.npy"):
        load_exported_patterns(tmp_path)
    np.save(tmp_path / "pattern_01_neg.npy", np.zeros(50, dtype=np.float32))
    with pytest.raises(LumimvsError, match="pattern_01_neg.npy"):
        load_exported_patterns(tmp_path)
    np.save(tmp_path / "pattern_01_neg.npy", np.zeros(96, dtype=np.float32))
    (tmp_path / "pattern_02_pos.png").unlink()
    with pytest.raises(LumimvsError, match="pattern_02_pos.png"):
        load_exported_patterns(tmp_path)
    (tmp_path / "patterns.json").write_text("{not json")
    with pytest.raises(LumimvsError, match="patterns.json"):
        load_exported_patterns(tmp_path)
    with pytest.raises(LumimvsError, match="patterns.json"):
        load_exported_patterns(tmp_path / "nowhere")
