"""COLMAP files: dense maps (``stereo/depth_maps/*.bin``, ``stereo/normal_maps/*.bin``), text
sparse models (``cameras.txt``, ``images.txt``, ``points3D.txt``), ``fused.ply`` and
``fused.ply.vis``, and a whole dense workspace. No pycolmap needed (the tests read everything back
with it).

Pixel centres: COLMAP's dense code (PatchMatch, fusion) puts the centre of pixel ``(col, row)`` at
image coordinates ``(col, row)``, as lumimvs does, so every file here carries lumimvs' ``K``
unchanged (``docs/conventions.md``, "COLMAP files").

Dense maps:

Layout: an ASCII header ``width&height&channels&`` followed by ``width * height * channels``
little-endian float32 values, channel-planar and row-major within a channel (equivalently
column-major ``(width, height, channels)``): value ``(row, col, c)`` is at index
``c * width * height + row * width + col``. A depth map has 1 channel; a normal map has 3, so its
memory is planar ``(3, H, W)``, which is the layout lumimvs uses for normals anyway.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lumimvs.errors import FormatError
from lumimvs.io.files import atomic_path


def write_colmap_array(path: str | Path, array: np.ndarray) -> Path:
    """Write ``(H, W)`` (one channel) or ``(C, H, W)`` (planar) as a COLMAP ``.bin`` map."""
    a = np.asarray(array, dtype="<f4")
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3:
        raise FormatError(path, None, f"expected an (H, W) or (C, H, W) array, got shape {a.shape}")
    C, H, W = a.shape
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(f"{W}&{H}&{C}&".encode("ascii"))
        f.write(np.ascontiguousarray(a).tobytes())
    return path


def read_colmap_array(path: str | Path) -> np.ndarray:
    """Read a COLMAP ``.bin`` map as ``(H, W)`` (one channel) or ``(C, H, W)`` float32."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, "no such file")
    data = path.read_bytes()
    parts, pos = [], 0
    for _ in range(3):
        amp = data.find(b"&", pos)
        if amp < 0 or amp - pos > 20:
            raise FormatError(path, "header", "expected 'width&height&channels&'")
        try:
            parts.append(int(data[pos:amp]))
        except ValueError:
            raise FormatError(path, "header", f"not an integer: {data[pos:amp][:20]!r}") from None
        pos = amp + 1
    W, H, C = parts
    if W <= 0 or H <= 0 or C <= 0:
        raise FormatError(path, "header", f"invalid size {W} x {H} x {C}")
    n = W * H * C
    if len(data) - pos != 4 * n:
        raise FormatError(path, None, f"expected {4 * n} bytes of float32 data for {W} x {H} x {C}, "
                                      f"found {len(data) - pos}")
    a = np.frombuffer(data, "<f4", count=n, offset=pos).reshape(C, H, W).astype(np.float32)
    return a[0] if C == 1 else a


def write_depth_map(path, depth) -> Path:
    return write_colmap_array(path, np.asarray(depth)[None] if np.asarray(depth).ndim == 2 else depth)


def write_normal_map(path, normal) -> Path:
    """``normal``: ``(3, H, W)`` (lumimvs layout)."""
    normal = np.asarray(normal)
    if normal.ndim != 3 or normal.shape[0] != 3:
        raise FormatError(path, None, f"normal map must be (3, H, W), got {normal.shape}")
    return write_colmap_array(path, normal)


def read_depth_map(path) -> np.ndarray:
    a = read_colmap_array(path)
    if a.ndim != 2:
        raise FormatError(path, "header", f"a depth map has 1 channel, found {a.shape[0]}")
    return a


def read_normal_map(path) -> np.ndarray:
    a = read_colmap_array(path)
    if a.ndim != 3 or a.shape[0] != 3:
        raise FormatError(path, "header", "a normal map has 3 channels")
    return a


def _quaternion(R: np.ndarray) -> np.ndarray:
    """``(qw, qx, qy, qz)`` of a rotation matrix (Hamilton, COLMAP's order), ``qw >= 0``."""
    R = np.asarray(R, np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2 * np.sqrt(tr + 1)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2 * np.sqrt(1 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2 * np.sqrt(1 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2 * np.sqrt(1 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q) / np.linalg.norm(q)
    return -q if q[0] < 0 else q


def _g(x) -> str:
    return f"{float(x):.17g}"


def project(K, cam_from_object, points) -> tuple[np.ndarray, np.ndarray]:
    """Object-frame points ``(P, 3)`` -> pixels ``(P, 2)`` (lumimvs' convention, which is also that
    of the files written here) and camera depths ``(P,)``."""
    K, T = np.asarray(K, np.float64), np.asarray(cam_from_object, np.float64)
    Y = np.asarray(points, np.float64).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
    z = Y[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([(K[0, 0] * Y[:, 0] + K[0, 1] * Y[:, 1]) / z + K[0, 2], K[1, 1] * Y[:, 1] / z + K[1, 2]], -1)
    return uv, z


def _check_pinhole(K) -> np.ndarray:
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3) or K[0, 1] != 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise FormatError(None, "K", f"COLMAP's PINHOLE camera has no skew: need [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "
                                     f"got {K.tolist()}")
    return K


def write_sparse_text(folder: str | Path, K, width: int, height: int, cams_from_object, names, points=None,
                      tracks=None, colors=None) -> Path:
    """A COLMAP text model: ``cameras.txt`` (one PINHOLE camera, ``K`` unchanged), ``images.txt``
    (``cam_from_world`` = ``cams_from_object[i]``, image id ``i + 1``) and ``points3D.txt``.

    ``points (P, 3)`` with ``tracks``: per point the views that see it; each observation is the
    point's exact projection, so the reprojection errors are 0. COLMAP's view selection (fusion,
    ``__auto__`` in patch-match.cfg) ranks views by their shared points.
    """
    K = _check_pinhole(K)
    folder = Path(folder)
    n = len(cams_from_object)
    pts = np.zeros((0, 3)) if points is None else np.asarray(points, np.float64).reshape(-1, 3)
    tracks = [[] for _ in range(len(pts))] if tracks is None else [[int(v) for v in t] for t in tracks]
    if len(tracks) != len(pts) or any(not 0 <= v < n for t in tracks for v in t):
        raise FormatError(None, "tracks", f"need one list of view indices (0..{n - 1}) per point")
    cols = np.full((len(pts), 3), 128, np.uint8) if colors is None else np.asarray(colors, np.uint8).reshape(-1, 3)
    obs: list[list[tuple[float, float, int]]] = [[] for _ in range(n)]
    point_lines = []
    for p, track in enumerate(tracks):
        if not track:
            continue
        elems = []
        for v in track:
            uv, _ = project(K, cams_from_object[v], pts[p])
            elems.append(f"{v + 1} {len(obs[v])}")
            obs[v].append((uv[0, 0], uv[0, 1], p + 1))
        point_lines.append(f"{p + 1} {_g(pts[p, 0])} {_g(pts[p, 1])} {_g(pts[p, 2])} {cols[p, 0]} {cols[p, 1]} {cols[p, 2]} 0 "
                           + " ".join(elems))
    cam = (f"# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
           f"# Number of cameras: 1\n1 PINHOLE {int(width)} {int(height)} {_g(K[0, 0])} {_g(K[1, 1])} {_g(K[0, 2])} "
           f"{_g(K[1, 2])}\n")
    img = ["# Image list with two lines of data per image:", "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
           "#   POINTS2D[] as (X, Y, POINT3D_ID)", f"# Number of images: {n}"]
    for i in range(n):
        T = np.asarray(cams_from_object[i], np.float64)
        q = _quaternion(T[:3, :3])
        img.append(" ".join([str(i + 1), *map(_g, q), *map(_g, T[:3, 3]), "1", str(names[i])]))
        img.append(" ".join(f"{_g(u)} {_g(v)} {pid}" for u, v, pid in obs[i]))
    pts_txt = ["# 3D point list with one line of data per point:",
               "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
               f"# Number of points: {len(point_lines)}"] + point_lines
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / "cameras.txt") as tmp:
        tmp.write_text(cam)
    with atomic_path(folder / "images.txt") as tmp:
        tmp.write_text("\n".join(img) + "\n")
    with atomic_path(folder / "points3D.txt") as tmp:
        tmp.write_text("\n".join(pts_txt) + "\n")
    return folder


def write_fused_ply(path: str | Path, xyz, normal, color) -> Path:
    """``fused.ply`` as COLMAP writes it: binary little-endian vertices with float ``x y z nx ny nz``
    and uchar ``red green blue``."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    arr = np.zeros(len(xyz), np.dtype([(k, "<f4") for k in ("x", "y", "z", "nx", "ny", "nz")]
                                      + [(k, "u1") for k in ("red", "green", "blue")]))
    arr["x"], arr["y"], arr["z"] = xyz.T
    arr["nx"], arr["ny"], arr["nz"] = np.asarray(normal, np.float64).reshape(-1, 3).T
    arr["red"], arr["green"], arr["blue"] = np.asarray(color, np.uint8).reshape(-1, 3).T
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(xyz)}"]
    header += [f"property float {k}" for k in ("x", "y", "z", "nx", "ny", "nz")]
    header += [f"property uchar {k}" for k in ("red", "green", "blue")] + ["end_header"]
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(arr.tobytes())
    return path


def write_points_visibility(path: str | Path, visibility) -> Path:
    """``fused.ply.vis``: uint64 point count, then per point a uint32 count and that many uint32
    image indices (0-based, the order of the workspace's images), little-endian."""
    parts = [np.array([len(visibility)], "<u8").tobytes()]
    for v in visibility:
        v = np.asarray(v, np.int64).reshape(-1)
        parts.append(np.concatenate([[len(v)], v]).astype("<u4").tobytes())
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(b"".join(parts))
    return path


def read_points_visibility(path: str | Path) -> list[np.ndarray]:
    """The per-point image indices of a ``fused.ply.vis``."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, "no such file")
    data = path.read_bytes()
    if len(data) < 8:
        raise FormatError(path, None, "truncated (no point count)")
    n = int(np.frombuffer(data, "<u8", 1)[0])
    words = np.frombuffer(data, "<u4", offset=8, count=(len(data) - 8) // 4)
    out, pos = [], 0
    for _ in range(n):
        if pos >= len(words) or pos + 1 + int(words[pos]) > len(words):
            raise FormatError(path, None, f"truncated: {n} points announced, {len(out)} complete")
        k = int(words[pos])
        out.append(words[pos + 1:pos + 1 + k].astype(np.int64))
        pos += 1 + k
    if pos != len(words) or (len(data) - 8) % 4:
        raise FormatError(path, None, "trailing bytes after the last point")
    return out


def write_dense_workspace(path: str | Path, K, cams_from_object, depths, normals, images=None, sparse_points=None,
                          suffix: str = "geometric", names=None, sparse_visibility=None, sparse_colors=None,
                          fused=None, fused_visibility=None, sources=None) -> Path:
    """A COLMAP dense workspace that ``colmap stereo_fusion`` / ``patch_match_stereo`` (or
    pycolmap's) read: ``images/``, ``sparse/`` (text model), ``stereo/{depth,normal}_maps/NAME.SUFFIX.bin``,
    ``stereo/consistency_graphs/`` (empty), ``stereo/patch-match.cfg``, ``stereo/fusion.cfg``, and
    with ``fused`` also ``fused.ply`` + ``fused.ply.vis``.

    ``K`` is written unchanged: COLMAP's dense code puts the centre of pixel ``(col, row)`` at
    ``(col, row)``, lumimvs' convention. Checked with ``pycolmap.stereo_fusion`` on ground-truth
    maps of a sphere: with ``cx + 0.5`` its fused points lie 0.52 mm (median, 0.2 px) off the
    surface, without it 0.077 mm, like lumimvs' fusion.

    ``images``: per view ``(H, W, 3)`` uint8 (grey if None). ``sparse_points``: ``(P, 3)`` object-
    frame points, tracked in every view that has them in front of the camera and inside the image,
    and (``sparse_visibility (P, n)`` bool) sees them; points seen by fewer than two views are left
    out. ``fused``: ``(xyz, normal, color)`` of the fused cloud; ``fused_visibility``: per fused
    point its view indices. ``sources``: per view its source views for ``patch-match.cfg``
    (default ``__auto__, 20``, COLMAP's ranking by shared sparse points).
    """
    from PIL import Image

    path = Path(path)
    n = len(depths)
    H, W = np.asarray(depths[0]).shape
    names = names or [f"{i:02d}.png" for i in range(n)]
    K = _check_pinhole(K)
    for sub in ("images", "sparse", "stereo/depth_maps", "stereo/normal_maps", "stereo/consistency_graphs"):
        (path / sub).mkdir(parents=True, exist_ok=True)
    sparse = np.zeros((0, 3)) if sparse_points is None else np.asarray(sparse_points, np.float64).reshape(-1, 3)
    seen = np.zeros((len(sparse), n), bool)
    for i in range(n):
        uv, z = project(K, cams_from_object[i], sparse)
        seen[:, i] = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
    if sparse_visibility is not None:
        seen &= np.asarray(sparse_visibility, bool)
    keep = seen.sum(1) >= 2
    write_sparse_text(path / "sparse", K, W, H, cams_from_object, names, sparse[keep],
                      [np.nonzero(r)[0] for r in seen[keep]], None if sparse_colors is None else
                      np.asarray(sparse_colors, np.uint8).reshape(-1, 3)[keep])
    for i in range(n):
        colour = np.full((H, W, 3), 128, np.uint8) if images is None else np.asarray(images[i], np.uint8)
        with atomic_path(path / "images" / names[i]) as tmp:
            Image.fromarray(colour).save(tmp)
        write_depth_map(path / "stereo" / "depth_maps" / f"{names[i]}.{suffix}.bin", np.asarray(depths[i], np.float32))
        write_normal_map(path / "stereo" / "normal_maps" / f"{names[i]}.{suffix}.bin", np.asarray(normals[i], np.float32))
    with atomic_path(path / "stereo" / "fusion.cfg") as tmp:
        tmp.write_text("".join(f"{nm}\n" for nm in names))
    src = ["__auto__, 20" if sources is None else ", ".join(names[int(k)] for k in sources[i]) for i in range(n)]
    with atomic_path(path / "stereo" / "patch-match.cfg") as tmp:
        tmp.write_text("".join(f"{nm}\n{s}\n" for nm, s in zip(names, src)))
    if fused is not None:
        xyz, nrm, col = fused
        write_fused_ply(path / "fused.ply", xyz, nrm, col)
        write_points_visibility(path / "fused.ply.vis", fused_visibility if fused_visibility is not None
                                else [[] for _ in range(len(np.asarray(xyz).reshape(-1, 3)))])
    return path
