import numpy as np
import pytest

from lumimvs.rig import FACES, BoxLayout, get_preset


@pytest.mark.parametrize("n", [4, 16, 64])
def test_cross_picture_round_trip(n, rng):
    layout = BoxLayout(n, 10.0 * 64 / n, (368.0, 368.0, 357.0))
    v = rng.normal(size=layout.n_leds)
    img = layout.to_image(v, fill=np.nan)
    assert img.shape == (4 * n, 3 * n)
    assert np.sum(~np.isnan(img)) == layout.n_leds  # one pixel per LED, no collisions
    np.testing.assert_array_equal(layout.from_image(img), v)
    rgb = rng.normal(size=(layout.n_leds, 3))
    np.testing.assert_array_equal(layout.from_image(layout.to_image(rgb)), rgb)
    assert layout.valid_mask().sum() == layout.n_leds


def test_cross_is_the_unfolded_box():
    rig = get_preset("lightstage-paper")
    layout = rig.leds.layout
    pos = rig.leds.positions
    coords = np.stack([layout.to_image(pos[:, a], fill=np.nan) for a in range(3)], -1)
    # picture neighbours are box neighbours: within a face 10 mm apart; across a shared
    # edge of two faces, both LEDs are near that edge (distance well under 2 pitches + box gap)
    d_right = np.linalg.norm(coords[:, 1:] - coords[:, :-1], axis=-1)
    d_down = np.linalg.norm(coords[1:] - coords[:-1], axis=-1)
    for d in (d_right, d_down):
        d = d[~np.isnan(d)]
        assert np.all(d < 90), d.max()
        assert np.mean(np.isclose(d, 10.0)) > 0.98
    # the centre tile is the far wall (+x), the camera wall (-x) is at the bottom
    n = layout.leds_per_side
    face = layout.to_image(layout.face_index(), fill=-1)
    assert FACES[face[n + n // 2, n + n // 2]] == "+x"
    assert FACES[face[3 * n + 1, n + 1]] == "-x"
    assert FACES[face[n // 2, n + 1]] == "+z"
    assert face[0, 0] == -1


def test_from_image_rejects_wrong_shape():
    layout = BoxLayout(4, 40.0, (368.0, 368.0, 357.0))
    with pytest.raises(ValueError, match="LED picture"):
        layout.from_image(np.zeros((10, 10)))
    with pytest.raises(ValueError, match="per-LED"):
        layout.to_image(np.zeros(5))
