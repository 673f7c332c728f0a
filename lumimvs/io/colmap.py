"""COLMAP dense maps (``stereo/depth_maps/*.bin``, ``stereo/normal_maps/*.bin``).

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


def write_dense_workspace(path: str | Path, K, cams_from_object, depths, normals, images=None, sparse_points=None,
                          suffix: str = "geometric", names=None, sparse_visibility=None) -> Path:
    """A COLMAP dense workspace (``images/``, ``sparse/``, ``stereo/``) that ``colmap stereo_fusion``
    (or ``pycolmap.stereo_fusion``) reads. Needs pycolmap (a dev dependency).

    ``K`` is written unchanged: COLMAP's dense code (PatchMatch and fusion) puts the centre of
    pixel ``(col, row)`` at ``(col, row)``, i.e. lumimvs' convention, unlike its sparse code
    (``+0.5``). Checked with ``pycolmap.stereo_fusion`` on ground-truth maps of a sphere: with
    ``cx + 0.5`` its fused points lie 0.52 mm (median, 0.2 px) off the surface, without it
    0.077 mm, like lumimvs' fusion. (The sparse model written here then carries this dense
    convention.) ``images``:
    per view ``(H, W, 3)`` uint8 (grey if None). ``sparse_points``: ``(P, 3)`` object-frame points
    written with tracks in every view that sees them in front of the camera and inside the image;
    COLMAP derives the overlapping views of fusion from these shared points (ranked by their
    number). ``sparse_visibility``: optional ``(P, n)`` bool, which views see which point (e.g.
    front-facing only); without it every view that has a point in its image sees it.
    """
    import pycolmap
    from PIL import Image

    path = Path(path)
    n = len(depths)
    H, W = np.asarray(depths[0]).shape
    names = names or [f"{i:02d}.png" for i in range(n)]
    for sub in ("images", "sparse", "stereo/depth_maps", "stereo/normal_maps", "stereo/consistency_graphs"):
        (path / sub).mkdir(parents=True, exist_ok=True)
    K = np.asarray(K, np.float64)
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model="PINHOLE", width=W, height=H,
                          params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=1)
    rec.add_camera_with_trivial_rig(cam)
    sparse = np.zeros((0, 3)) if sparse_points is None else np.asarray(sparse_points, np.float64)
    obs: dict[int, list[tuple[int, int]]] = {}
    for i in range(n):
        T = np.asarray(cams_from_object[i], np.float64)
        Y = sparse @ T[:3, :3].T + T[:3, 3]
        z = Y[:, 2]
        uv = np.stack([K[0, 0] * Y[:, 0] / z + K[0, 2], K[1, 1] * Y[:, 1] / z + K[1, 2]], -1)
        ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
        if sparse_visibility is not None:
            ok &= np.asarray(sparse_visibility, bool)[:, i]
        idx = np.nonzero(ok)[0]
        img = pycolmap.Image(name=names[i], keypoints=uv[idx] + 0.5, camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(T[:3, :3]), T[:3, 3]))
        for k, p in enumerate(idx):
            obs.setdefault(int(p), []).append((i + 1, k))
        colour = np.full((H, W, 3), 128, np.uint8) if images is None else np.asarray(images[i], np.uint8)
        Image.fromarray(colour).save(path / "images" / names[i])
        write_depth_map(path / "stereo" / "depth_maps" / f"{names[i]}.{suffix}.bin", np.asarray(depths[i], np.float32))
        write_normal_map(path / "stereo" / "normal_maps" / f"{names[i]}.{suffix}.bin", np.asarray(normals[i], np.float32))
    for p, track in obs.items():
        if len(track) < 2:
            continue
        tr = pycolmap.Track()
        for image_id, k in track:
            tr.add_element(image_id, k)
        rec.add_point3D(sparse[p], tr, np.array([128, 128, 128], np.uint8))
    rec.write_binary(str(path / "sparse"))
    (path / "stereo" / "fusion.cfg").write_text("".join(f"{nm}\n" for nm in names))
    (path / "stereo" / "patch-match.cfg").write_text("".join(f"{nm}\n__auto__, 20\n" for nm in names))
    return path

