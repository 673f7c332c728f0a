import numpy as np
import pytest
import torch

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.colmap import (
    read_colmap_array,
    read_depth_map,
    read_normal_map,
    write_depth_map,
    write_normal_map,
)
from lumimvs.io.ply import read_ply, read_points_ply, write_points_ply
from lumimvs.mvs import PatchMatchConfig, run_patchmatch


def test_colmap_bin_layout(tmp_path):
    d = np.arange(12, dtype=np.float32).reshape(3, 4)  # H = 3, W = 4
    p = write_depth_map(tmp_path / "d.bin", d)
    raw = p.read_bytes()
    assert raw.startswith(b"4&3&1&")
    # row-major within the channel: (row 0, col 1) is the second value
    vals = np.frombuffer(raw[len(b"4&3&1&"):], "<f4")
    assert vals[1] == d[0, 1] and vals[4] == d[1, 0]
    assert np.array_equal(read_depth_map(p), d)
    n = np.random.default_rng(0).normal(size=(3, 3, 4)).astype(np.float32)
    q = write_normal_map(tmp_path / "n.bin", n)
    assert q.read_bytes().startswith(b"4&3&3&")
    assert np.array_equal(read_normal_map(q), n)  # planar (3, H, W) in memory


def test_colmap_bin_errors(tmp_path):
    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"4&3&1&" + b"\0" * 10)
    with pytest.raises(FormatError, match="bytes of float32"):
        read_colmap_array(bad)
    bad.write_bytes(b"nonsense")
    with pytest.raises(FormatError, match="header"):
        read_colmap_array(bad)
    with pytest.raises(FormatError, match="no such file"):
        read_colmap_array(tmp_path / "missing.bin")


def test_ply_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(10, 3))
    n = rng.normal(size=(10, 3))
    p = write_points_ply(tmp_path / "a.ply", xyz, n, rng.integers(0, 255, (10, 3)), np.arange(10))
    head = p.read_bytes()[:400]
    assert b"binary_little_endian" in head and b"property int views" in head and b"property uchar red" in head
    arr = read_ply(p)
    assert np.array_equal(arr["views"], np.arange(10))
    x2, n2 = read_points_ply(p)
    assert np.allclose(x2, xyz, atol=1e-5) and np.allclose(n2, n, atol=1e-6)
    empty = write_points_ply(tmp_path / "empty.ply", np.zeros((0, 3)))
    with pytest.raises(FormatError, match="no points"):
        read_points_ply(empty)
    assert len(read_ply(empty, require_points=False)) == 0
    (tmp_path / "junk.ply").write_bytes(b"hello")
    with pytest.raises(FormatError, match="not a PLY"):
        read_ply(tmp_path / "junk.ply")
    trunc = tmp_path / "trunc.ply"
    trunc.write_bytes(p.read_bytes()[:-20])
    with pytest.raises(FormatError, match="truncated"):
        read_ply(trunc)


def test_patchmatch_bad_inputs():
    K = np.array([[50.0, 0, 7.5], [0, 50.0, 5.5], [0, 0, 1]])
    cams = [np.eye(4), np.eye(4)]
    cams[1][0, 3] = -20
    a, b = torch.rand(4, 12, 16), torch.rand(4, 12, 16)
    cfg = PatchMatchConfig(depth_min=100, depth_max=200, num_iterations=1)
    with pytest.raises(LumimvsError, match="differ in size"):
        run_patchmatch([a, torch.rand(4, 12, 15)], K, cams, 0, [1], cfg)
    with pytest.raises(LumimvsError, match="differ in size"):
        run_patchmatch([a, torch.rand(3, 12, 16)], K, cams, 0, [1], cfg)
    with pytest.raises(LumimvsError, match="every view needs a camera"):
        run_patchmatch([a, b], K, cams[:1], 0, [1], cfg)
    with pytest.raises(LumimvsError, match="camera of view 1"):
        run_patchmatch([a, b], K, [cams[0], None], 0, [1], cfg)
    with pytest.raises(LumimvsError, match="mask of view 0 is empty"):
        run_patchmatch([a, b], K, cams, 0, [1], cfg, masks=[torch.zeros(12, 16, dtype=torch.bool)] * 2)
    with pytest.raises(LumimvsError, match="out of range"):
        run_patchmatch([a, b], K, cams, 0, [5], cfg)
    with pytest.raises(LumimvsError, match="depth_min"):
        PatchMatchConfig(depth_min=10)
    with pytest.raises(LumimvsError, match="odd"):
        PatchMatchConfig(propagation_distances=(2,))


def test_patchmatch_masked_pixels_and_device():
    K = np.array([[50.0, 0, 7.5], [0, 50.0, 5.5], [0, 0, 1]])
    cams = [np.eye(4), np.eye(4)]
    cams[1][0, 3] = -20
    imgs = [torch.rand(1, 12, 16, dtype=torch.float64) for _ in range(2)]
    m = torch.zeros(12, 16, dtype=torch.bool)
    m[3:9, 4:12] = True
    cfg = PatchMatchConfig(depth_min=100, depth_max=200, num_iterations=1, window_radius=1, filter=False)
    d, n, _ = run_patchmatch(imgs, K, cams, 0, [1], cfg, masks=[m, torch.ones_like(m)])
    assert d.dtype == torch.float64 and d.device == imgs[0].device
    assert torch.all(d[~m] == 0) and torch.all(d[m] > 0)
    assert torch.allclose(n[:, m].norm(dim=0), torch.ones(int(m.sum()), dtype=torch.float64))


def test_write_read_maps(tmp_path):
    from lumimvs.mvs.maps import read_maps, write_maps

    rng = np.random.default_rng(0)
    d = rng.uniform(400, 500, (6, 8)).astype(np.float32)
    d[0, 0] = 0
    n = rng.normal(size=(3, 6, 8)).astype(np.float32)
    paths = write_maps(tmp_path, "03", torch.from_numpy(d), torch.from_numpy(n), cost=np.zeros((6, 8)))
    d2, n2 = read_maps(tmp_path, "03")
    assert np.array_equal(d2, d) and np.array_equal(n2, n)
    assert np.array_equal(read_depth_map(paths["colmap_depth"]), d)
    assert paths["preview_depth"].read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(FormatError, match="no such file"):
        read_maps(tmp_path, "04")


# ------------------------------------------------------------ malformed PLY (issue 17)
@pytest.mark.parametrize("body,match", [
    (b"ply\nformat binary_little_endian 1.0\nelement vertex -5\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n" + b"\0" * 48, "COUNT >= 0"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
     b"1 2 3\n4 5\n7 8 9\n", r"vertex 1 .* has 2 values"),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
     b"1 2 3\n4 5 six\n", "not numbers"),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
     b"1 2 3\nnan 5 6\n", "NaN or inf"),
    (b"ply\nformat ascii 1.0\nelement vertex lots\nproperty float x\nend_header\n", "COUNT"),
    (b"ply\nformat\nend_header\n", "format"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header", "line break"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float\nend_header\n", "property TYPE NAME"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
     b"1 2 \xff\n", "non-ASCII"),
])
def test_malformed_ply_is_a_clear_error(tmp_path, body, match):
    p = tmp_path / "bad.ply"
    p.write_bytes(body)
    with pytest.raises(FormatError, match=match) as e:
        read_points_ply(p)
    assert "bad.ply" in str(e.value)


def test_negative_vertex_count_does_not_read_the_whole_file(tmp_path):
    # np.frombuffer(count=-1) reads everything: a negative count used to load the faces as points
    p = write_points_ply(tmp_path / "p.ply", np.zeros((4, 3)))
    p.write_bytes(p.read_bytes().replace(b"element vertex 4", b"element vertex -1"))
    with pytest.raises(FormatError):
        read_ply(p)


def test_points_visibility_round_trip_and_errors(tmp_path):
    from lumimvs.io.colmap import read_points_visibility, write_points_visibility

    vis = [[0, 3, 5], [], [7]]
    p = write_points_visibility(tmp_path / "fused.ply.vis", vis)
    raw = p.read_bytes()
    assert raw[:8] == (3).to_bytes(8, "little") and raw[8:12] == (3).to_bytes(4, "little")  # COLMAP's layout
    assert [v.tolist() for v in read_points_visibility(p)] == vis
    p.write_bytes(raw[:-4])
    with pytest.raises(FormatError, match="truncated"):
        read_points_visibility(p)
    p.write_bytes(raw + b"\0\0\0\0")
    with pytest.raises(FormatError, match="trailing"):
        read_points_visibility(p)


def test_sparse_text_model_read_by_pycolmap(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    from scipy.spatial.transform import Rotation

    from lumimvs.io.colmap import write_sparse_text

    rng = np.random.default_rng(2)
    K = np.array([[300.0, 0, 63.0], [0, 310.0, 47.5], [0, 0, 1]])
    # random rotations, and half turns (trace -1: the quaternion's other branches)
    rotations = list(Rotation.random(6, random_state=3).as_matrix()) + [np.diag(d) for d in ([1.0, -1, -1], [-1.0, 1, -1],
                                                                                           [-1.0, -1, 1])]
    cams = []
    for q in rotations:
        T = np.eye(4)
        T[:3, :3] = q
        T[:3, 3] = -q @ (-(q.T @ [0, 0, 1.0]) * 400)             # camera 400 mm from the origin, looking at it
        cams.append(T)
    pts = rng.normal(scale=20, size=(5, 3))
    write_sparse_text(tmp_path, K, 128, 96, cams, [f"{i}.png" for i in range(len(cams))], pts,
                      [[0, 1], [2, 3, 4], [5, 0], [1, 2], []])
    rec = pycolmap.Reconstruction(str(tmp_path))
    assert rec.num_points3D() == 4 and rec.compute_mean_reprojection_error() < 1e-9
    for i, T in enumerate(cams):
        assert np.allclose(rec.image(i + 1).cam_from_world().matrix(), T[:3], atol=1e-12)
    with pytest.raises(FormatError, match="skew"):
        write_sparse_text(tmp_path, K + np.array([[0, 1, 0], [0, 0, 0], [0, 0, 0]]), 128, 96, cams, list("abcdefghi"))
