"""``lumimvs export idr``: a capture or reconstruction in the layout of IDR / NeuS and of the
normal-based methods built on it (SuperNormal, RNb-NeuS); formats in ``docs/exports.md``.

``cameras.npz`` holds per view ``world_mat_i = [[K, 0], [0, 1]] @ cam_from_object_i`` (object frame,
mm, ``K`` unchanged: those loaders shoot the ray of pixel ``(u, v)`` through ``K^-1 (u, v, 1)``)
and ``scale_mat_i``, which maps the unit sphere onto a sphere around the object
(``x_object = scale_mat_i @ x_unit``). Normals: ``normal/`` as RNb-NeuS reads them (camera frame,
16-bit PNG) and ``normal_world/`` as SuperNormal reads them (object frame, float EXR).
"""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np

from lumimvs.capture.format import Capture, load_capture
from lumimvs.errors import LumimvsError
from lumimvs.export.source import check_undistorted, colour_images, load_reconstruction
from lumimvs.io.files import atomic_folder, atomic_path, write_json_atomic
from lumimvs.io.images import write_png
from lumimvs.mvs.geometry import cams_from_object

NORMALS = ("auto", "mvs", "photometric-stereo", "none")


def write_exr(path: str | Path, rgb: np.ndarray) -> Path:
    """An uncompressed scanline OpenEXR file of float32 ``(H, W, 3)`` as channels R, G, B."""
    a = np.asarray(rgb, np.float32)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"write_exr: expected (H, W, 3), got {a.shape}")
    H, W, _ = a.shape

    def attr(name: str, kind: str, value: bytes) -> bytes:
        return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(value)) + value

    chans = b"".join(c.encode() + b"\0" + struct.pack("<iB3xii", 2, 0, 1, 1) for c in "BGR") + b"\0"  # FLOAT, sorted
    box = struct.pack("<iiii", 0, 0, W - 1, H - 1)
    header = (struct.pack("<ii", 20000630, 2) + attr("channels", "chlist", chans) + attr("compression", "compression", b"\0")
              + attr("dataWindow", "box2i", box) + attr("displayWindow", "box2i", box) + attr("lineOrder", "lineOrder", b"\0")
              + attr("pixelAspectRatio", "float", struct.pack("<f", 1.0))
              + attr("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0))
              + attr("screenWindowWidth", "float", struct.pack("<f", 1.0)) + b"\0")
    line = 8 + 3 * 4 * W
    start = len(header) + 8 * H
    offsets = np.arange(H, dtype="<u8") * line + start
    planar = np.ascontiguousarray(a[:, :, ::-1].transpose(0, 2, 1)).astype("<f4")  # per line: B, G, R runs
    blocks = b"".join(struct.pack("<ii", y, 3 * 4 * W) + planar[y].tobytes() for y in range(H))
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(header + offsets.tobytes() + blocks)
    return path


def encode_normals_rnb(n_cam: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """RNb-NeuS's normal PNG: ``((nx, -ny, -nz) + 1) / 2`` of camera-frame (OpenCV) normals, 16-bit
    RGB; off the mask the zero vector (grey 32768)."""
    n = np.where(mask[..., None], n_cam, 0.0) * np.array([1.0, -1.0, -1.0])
    return np.clip(np.round((n + 1) / 2 * 65535), 0, 65535).astype(np.uint16)


def decode_normals_rnb(png: np.ndarray) -> np.ndarray:
    """The camera-frame normals of :func:`encode_normals_rnb` (as RNb-NeuS's loader decodes them)."""
    return (png.astype(np.float64) / 65535 * 2 - 1) * np.array([1.0, -1.0, -1.0])


def visual_hull_sphere(capture: Capture, masks, cams, step: float = 2.0, margin: float = 1.1) -> tuple[np.ndarray, float]:
    """Centre and radius of a sphere around the object: the bounding sphere of the working-volume
    grid points (``step`` mm apart) that project inside every view's mask (or outside its image),
    enlarged by ``margin`` and one grid step."""
    lo, hi = capture.rig.working_volume
    axes = [np.arange(lo[k], hi[k] + step / 2, step) for k in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    K = capture.rig.camera.K
    keep = np.ones(len(X), bool)
    for m, T in zip(masks, cams):
        H, W = m.shape
        Y = X @ T[:3, :3].T + T[:3, 3]
        u = np.round((K[0, 0] * Y[:, 0] + K[0, 1] * Y[:, 1]) / Y[:, 2] + K[0, 2]).astype(np.int64)
        v = np.round(K[1, 1] * Y[:, 1] / Y[:, 2] + K[1, 2]).astype(np.int64)
        inside = (Y[:, 2] > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        keep &= ~inside | m[np.clip(v, 0, H - 1), np.clip(u, 0, W - 1)]
    if not keep.any():
        raise LumimvsError(f"{capture.root}: the masks have no common object inside the rig's working volume "
                           "(no visual hull to scale the scene by)")
    P = X[keep]
    c = (P.min(0) + P.max(0)) / 2
    return c, float(np.linalg.norm(P - c, axis=1).max() * margin + step)


def _photometric_stereo(capture: Capture, v: int, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(albedo (H, W, C), normal (H, W, 3) object frame)`` by photometric stereo from the face photos."""
    from lumimvs.baselines.albedo_normal import albedo_normal_image

    img = albedo_normal_image(capture, v, mask)
    return img[..., :-3], img[..., -3:]


def export_idr(source: str | Path, out: str | Path, capture: str | Path | None = None, overwrite: bool = False,
               normals: str = "auto") -> Path:
    """Write ``source`` (a reconstruction folder or a capture folder) in the IDR layout to ``out``."""
    from lumimvs.features.transform import view_mask

    if normals not in NORMALS:
        raise LumimvsError(f"--normals must be one of {', '.join(NORMALS)}, got {normals!r}")
    source = Path(source)
    rec = None
    if (source / "capture.json").is_file():
        cap = load_capture(source)
        check_undistorted(cap)
    elif (source / "reconstruct.json").is_file() or not source.is_dir():
        rec = load_reconstruction(source, capture)
        cap = rec.capture
    else:
        raise LumimvsError(f"{source}: neither a capture (no capture.json) nor a reconstruction (no reconstruct.json)")
    if normals == "auto":
        normals = "mvs" if rec is not None else "photometric-stereo" if cap.has_set("faces") else "none"
    if normals == "photometric-stereo" and not cap.has_set("faces"):
        raise LumimvsError(f"{cap.root / 'capture.json'}: photometric-stereo normals need the 'faces' pattern set")
    if normals == "mvs" and rec is None:
        raise LumimvsError(f"{source}: --normals mvs needs a reconstruction folder (this is a capture)")
    V, K, cams = cap.num_views, cap.rig.camera.K, cams_from_object(cap)
    out = Path(out)
    with atomic_folder(out, overwrite) as tmp:
        masks = [rec.mask(v) if rec is not None else view_mask(cap, v) for v in range(V)]
        centre, radius = visual_hull_sphere(cap, masks, cams)
        scale = np.diag([radius, radius, radius, 1.0])
        scale[:3, 3] = centre
        K4 = np.eye(4)
        K4[:3, :3] = K
        mats = {}
        for i, T in enumerate(cams):
            world = K4 @ T
            mats.update({f"world_mat_{i}": world, f"world_mat_inv_{i}": np.linalg.inv(world),
                         f"scale_mat_{i}": scale, f"scale_mat_inv_{i}": np.linalg.inv(scale),
                         f"camera_mat_{i}": K4, f"camera_mat_inv_{i}": np.linalg.inv(K4)})
        with atomic_path(tmp / "cameras.npz") as f:
            np.savez(f, **mats)
        shutil.copyfile(tmp / "cameras.npz", tmp / "cameras_sphere.npz")  # the name NeuS and SuperNormal's configs use
        for i, img in enumerate(colour_images(cap)):
            write_png(tmp / "image" / f"{i:03d}.png", img)
            write_png(tmp / "mask" / f"{i:03d}.png", masks[i].astype(np.uint8) * 255)
        for i, T in enumerate(cams):
            if normals == "none":
                break
            R = T[:3, :3]
            if normals == "mvs":
                n_cam = np.moveaxis(rec.normal(i), 0, -1).astype(np.float64)
                valid = masks[i] & (rec.depth(i) > 0)
            else:
                albedo, n_obj = _photometric_stereo(cap, i, masks[i])
                n_cam = n_obj.astype(np.float64) @ R.T
                valid = masks[i]
                a = np.clip(albedo, 0, 1)
                a = np.repeat(a, 3, -1) if a.shape[-1] == 1 else a[..., :3]
                write_png(tmp / "albedo" / f"{i:03d}.png", np.round(a * 65535).astype(np.uint16))
            write_png(tmp / "normal" / f"{i:03d}.png", encode_normals_rnb(n_cam, valid))
            write_exr(tmp / "normal_world" / f"{i:03d}.exr", np.where(valid[..., None], n_cam @ R, 0.0))
        write_json_atomic(tmp / "lumimvs-export.json", {
            "format": "lumimvs.export-idr", "version": 1, "source": str(source.resolve()), "capture": str(cap.root.resolve()),
            "views": V, "frame": "object", "units": "mm", "normals": normals,
            "sphere": {"centre": centre.tolist(), "radius": radius}})
    return out
