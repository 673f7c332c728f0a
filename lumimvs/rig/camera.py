"""OpenCV pinhole camera with radial-tangential distortion.

Frame: OpenCV (x right, y down, z forward); pixel centres at integer coordinates, so the pixel
``(u, v)`` covers ``[u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]``. Distortion coefficients follow
OpenCV's order ``(k1, k2, p1, p2, k3)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lumimvs.errors import RigError

MAX_IMAGE_SIDE = 65535
"""Largest image width or height accepted (PNG's practical limit; 4096 x 3000 is the paper's sensor)."""
CAMERA_KEYS = ("width", "height", "K", "dist", "cam_from_world")


def _distort_normalized(x: np.ndarray, y: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


@dataclass
class Camera:
    """A calibrated camera.

    Attributes:
        width, height: image size in pixels.
        K: ``(3, 3)`` intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
        dist: ``(5,)`` OpenCV distortion ``(k1, k2, p1, p2, k3)``.
        cam_from_world: ``(4, 4)`` rigid transform, world (rig) frame -> camera frame, mm.
    """

    width: int
    height: int
    K: np.ndarray
    cam_from_world: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=np.float64)
        self.dist = np.asarray(self.dist, dtype=np.float64)
        self.cam_from_world = np.asarray(self.cam_from_world, dtype=np.float64)

    @property
    def world_from_cam(self) -> np.ndarray:
        R, t = self.cam_from_world[:3, :3], self.cam_from_world[:3, 3]
        out = np.eye(4)
        out[:3, :3] = R.T
        out[:3, 3] = -R.T @ t
        return out

    @property
    def center(self) -> np.ndarray:
        """Camera centre ``(3,)`` in the world frame, mm."""
        return self.world_from_cam[:3, 3]

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0))

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points ``(..., 3)`` -> pixels ``(..., 2)`` and depth ``(...)`` (camera z, mm)."""
        p = np.asarray(points_world, dtype=np.float64)
        pc = p @ self.cam_from_world[:3, :3].T + self.cam_from_world[:3, 3]
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = pc[..., 0] / z, pc[..., 1] / z
        if self.has_distortion:
            x, y = _distort_normalized(x, y, self.dist)
        K = self.K
        u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
        v = K[1, 1] * y + K[1, 2]
        return np.stack([u, v], axis=-1), z

    def undistort_normalized(self, xd: np.ndarray, yd: np.ndarray, iters: int = 30) -> tuple[np.ndarray, np.ndarray]:
        """Invert the distortion by fixed-point iteration (as OpenCV's ``undistortPoints``)."""
        if not self.has_distortion:
            return xd, yd
        k1, k2, p1, p2, k3 = self.dist
        x, y = xd.copy(), yd.copy()
        for _ in range(iters):
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x, y = (xd - dx) / radial, (yd - dy) / radial
        return x, y

    def pixel_rays(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(..., 2)`` -> ray origin ``(3,)`` and unit ray directions ``(..., 3)``, world frame."""
        uv = np.asarray(uv, dtype=np.float64)
        K = self.K
        yd = (uv[..., 1] - K[1, 2]) / K[1, 1]
        xd = (uv[..., 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        x, y = self.undistort_normalized(xd, yd)
        d_cam = np.stack([x, y, np.ones_like(x)], axis=-1)
        d_cam /= np.linalg.norm(d_cam, axis=-1, keepdims=True)
        d_world = d_cam @ self.world_from_cam[:3, :3].T
        return self.center, d_world

    def scaled(self, scale: float) -> Camera:
        """The same camera with the image resampled by ``scale`` (pixel-centre convention kept).

        A scale that is not a finite positive number, or gives an image under 1 pixel or over
        ``MAX_IMAGE_SIDE``, is a ``RigError`` naming ``--scale``.
        """
        if isinstance(scale, bool) or not isinstance(scale, (int, float, np.floating)) or not np.isfinite(scale) \
                or scale <= 0:
            raise RigError(None, "--scale", f"must be a finite number > 0, got {scale!r}")
        w, h = int(round(self.width * scale)), int(round(self.height * scale))
        if min(w, h) < 1 or max(w, h) > MAX_IMAGE_SIDE:
            raise RigError(None, "--scale", f"{scale!r} makes the {self.width} x {self.height} camera {w} x {h} pixels "
                           f"(each side must be 1..{MAX_IMAGE_SIDE})")
        sx, sy = w / self.width, h / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return Camera(w, h, K, self.cam_from_world.copy(), self.dist.copy())

    @staticmethod
    def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
        """``cam_from_world`` (4, 4) of a camera at ``eye`` looking at ``target`` with ``up`` up."""
        eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
        z = target - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, up)  # image right = forward x up, since image y points down
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        out = np.eye(4)
        out[:3, :3] = R
        out[:3, 3] = -R @ eye
        return out

    def to_dict(self) -> dict:
        return {
            "width": int(self.width),
            "height": int(self.height),
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "cam_from_world": {"R": self.cam_from_world[:3, :3].tolist(), "t": self.cam_from_world[:3, 3].tolist()},
        }

    @classmethod
    def from_dict(cls, d, source=None, where: str = "camera") -> Camera:
        from lumimvs.rig.validate import matrix, positive_int, require, unknown_keys

        require(d, (), source, where)
        unknown_keys(d, CAMERA_KEYS, source, where)
        require(d, ("width", "height", "K", "cam_from_world"), source, where)
        width = positive_int(d["width"], source, f"{where}.width", MAX_IMAGE_SIDE)
        height = positive_int(d["height"], source, f"{where}.height", MAX_IMAGE_SIDE)
        K = matrix(d["K"], (3, 3), source, f"{where}.K")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise RigError(source, f"{where}.K", "focal lengths fx, fy must be positive")
        if np.any(K[1, :2] != [0, K[1, 1]]) or np.any(K[2] != [0, 0, 1]):
            raise RigError(source, f"{where}.K", "must have the form [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
        dist = matrix(d.get("dist", [0.0] * 5), (5,), source, f"{where}.dist")
        cfw = d["cam_from_world"]
        unknown_keys(cfw, ("R", "t"), source, f"{where}.cam_from_world")
        require(cfw, ("R", "t"), source, f"{where}.cam_from_world")
        R = matrix(cfw["R"], (3, 3), source, f"{where}.cam_from_world.R")
        t = matrix(cfw["t"], (3,), source, f"{where}.cam_from_world.t")
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise RigError(source, f"{where}.cam_from_world.R", "not a rotation (R R^T != I or det < 0)")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        return cls(width, height, K, T, dist)
