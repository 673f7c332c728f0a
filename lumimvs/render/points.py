"""Batches of surface points with their local frames and GGX materials."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lumimvs.rig.turntable import rotation_z


@dataclass
class SurfacePoints:
    """``P`` surface points in the object frame (numpy arrays; the torch path converts).

    Attributes:
        position: ``(P, 3)`` mm.
        normal: ``(P, 3)`` unit normals (local z).
        tangent: ``(P, 3)`` unit tangents, orthogonal to the normal: the direction of ``alpha_x``
            (local x). The bitangent (local y) is ``normal x tangent``.
        rho_d: ``(P,)`` grey or ``(P, C)`` per-channel diffuse albedo.
        rho_s: ``(P,)`` specular albedo.
        alpha_x, alpha_y: ``(P,)`` GGX roughness along tangent and bitangent.
    """

    position: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    rho_d: np.ndarray
    rho_s: np.ndarray
    alpha_x: np.ndarray
    alpha_y: np.ndarray

    def __len__(self) -> int:
        return len(self.position)

    @property
    def bitangent(self) -> np.ndarray:
        return np.cross(self.normal, self.tangent)

    @property
    def rho_d_channels(self) -> np.ndarray:
        """``(P, C)`` diffuse albedo (``C = 1`` for grey)."""
        rd = np.asarray(self.rho_d)
        return rd[:, None] if rd.ndim == 1 else rd

    def rotated(self, theta) -> SurfacePoints:
        """The points turned by the turntable: ``Rz(theta) @ x``; ``theta`` scalar or ``(P,)``."""
        R = rotation_z(np.broadcast_to(np.asarray(theta, dtype=np.float64), (len(self),)))
        rot = lambda v: np.einsum("pij,pj->pi", R, v)  # noqa: E731
        return SurfacePoints(rot(self.position), rot(self.normal), rot(self.tangent),
                             self.rho_d, self.rho_s, self.alpha_x, self.alpha_y)

    def take(self, idx) -> SurfacePoints:
        return SurfacePoints(*(np.asarray(getattr(self, f))[idx] for f in
                               ("position", "normal", "tangent", "rho_d", "rho_s", "alpha_x", "alpha_y")))
