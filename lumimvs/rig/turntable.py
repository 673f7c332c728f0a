"""The turntable: axis +z through the origin; at view i the object is rotated by theta_i.

``world_point = Rz(theta_i) @ object_point``; camera and LEDs stay fixed in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_VIEWS = 10000
"""Turntable views at most (the paper's 24; a number beyond this is a typo, and allocates per view)."""


def rotation_z(theta) -> np.ndarray:
    """``(..., 3, 3)`` rotation about +z by ``theta`` (radians, counter-clockwise seen from +z)."""
    theta = np.asarray(theta, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


@dataclass
class Turntable:
    """Turntable angles of the views.

    Attributes:
        angles: ``(N,)`` rotation angle of the object at each view, radians.
    """

    angles: np.ndarray

    def __post_init__(self):
        self.angles = np.asarray(self.angles, dtype=np.float64).reshape(-1)

    @classmethod
    def uniform(cls, num_views: int) -> Turntable:
        """``num_views`` views at ``theta_i = 2 pi i / num_views``; 1 to ``MAX_VIEWS`` views (a
        ``RigError`` naming ``--views`` otherwise: a typo must not allocate per view)."""
        from lumimvs.errors import RigError

        if isinstance(num_views, bool) or not isinstance(num_views, (int, np.integer)) or not 1 <= num_views <= MAX_VIEWS:
            raise RigError(None, "turntable.num_views", f"the number of views (--views) must be an integer from 1 to "
                           f"{MAX_VIEWS}, got {num_views!r}")
        return cls(2 * np.pi * np.arange(num_views) / num_views)

    @property
    def num_views(self) -> int:
        return len(self.angles)

    def world_from_object(self, view: int) -> np.ndarray:
        """``(4, 4)`` transform of the object frame into the world frame at ``view``."""
        T = np.eye(4)
        T[:3, :3] = rotation_z(self.angles[view])
        return T

    def view_spec(self, view: int) -> np.ndarray:
        """The network's view specification ``[cos theta, sin theta]`` at ``view``."""
        t = self.angles[view]
        return np.array([np.cos(t), np.sin(t)])

    def to_dict(self) -> dict:
        uniform = np.allclose(self.angles, 2 * np.pi * np.arange(self.num_views) / self.num_views, atol=1e-12)
        if uniform:
            return {"num_views": self.num_views}
        return {"angles": self.angles.tolist()}
