"""Random training samples: lumitexel pairs of one surface point seen at two turntable angles.

The generator of DESIGN.md ("Samples"): position uniform in the rig's working volume, normal
uniform on the sphere, tangent angle U[0, pi) around the normal, alpha_x and alpha_y log-uniform
in [0.006, 0.5] with pairs where both exceed 0.35 rejected, rho_d U[0, 1], rho_s U[0, 10], and two
turntable angles at which the point faces the camera (n . w_o > 0). Everything is drawn from one
``numpy.random.Generator``, so a seed gives the same batch on every machine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lumimvs.render.lumitexel import render_lumitexels
from lumimvs.render.points import SurfacePoints
from lumimvs.rig.rig import Rig
from lumimvs.rig.turntable import rotation_z


@dataclass(frozen=True)
class SamplingConfig:
    """Distribution of the random surface points and views used to train the network."""

    alpha_range: tuple[float, float] = (0.006, 0.5)
    """GGX roughness range; alpha_x and alpha_y are drawn log-uniformly and independently."""
    alpha_reject_above: float = 0.35
    """A pair (alpha_x, alpha_y) with both above this is redrawn (very rough anisotropy is implausible)."""
    rho_d_range: tuple[float, float] = (0.0, 1.0)
    """Diffuse albedo range (uniform)."""
    rho_s_range: tuple[float, float] = (0.0, 10.0)
    """Specular albedo range (uniform)."""
    working_volume: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    """Min and max corner (mm, object frame) of the positions; ``None`` uses the rig's."""
    angle_candidates: int = 16
    """Turntable angles tried per point before the point itself is redrawn."""
    noise_sigma: float = 0.0
    """Multiplicative noise N(1, sigma) on every lumitexel entry (0 = none). The network's own
    measurement noise is applied by its pattern layer; this one is for robustness studies."""


@dataclass
class TrainingBatch:
    """``k`` points, each rendered at two turntable angles.

    Attributes:
        lumitexels: ``(k, 2, L)`` float32, grey lumitexels at angle 0 and angle 1 of each point.
        theta: ``(k, 2)`` float64 turntable angles, radians.
        view_spec: ``(k, 2, 2)`` float32 ``[cos theta, sin theta]`` (the network's view input).
        points: the object-frame points and materials.
    """

    lumitexels: np.ndarray
    theta: np.ndarray
    view_spec: np.ndarray
    points: SurfacePoints


def _orthonormal_tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to unit ``n (k, 3)`` and to each other (Duff et al. 2017)."""
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t1 = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], -1)
    t2 = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], -1)
    return t1, t2


def sample_points(rng: np.random.Generator, k: int, rig: Rig, cfg: SamplingConfig = SamplingConfig()) -> SurfacePoints:
    """``k`` random object-frame surface points with random GGX materials."""
    lo, hi = (np.asarray(cfg.working_volume) if cfg.working_volume is not None else rig.working_volume)
    pos = rng.uniform(lo, hi, size=(k, 3))
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t1, t2 = _orthonormal_tangents(n)
    phi = rng.uniform(0.0, np.pi, size=k)
    tangent = np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2
    log_lo, log_hi = np.log(cfg.alpha_range[0]), np.log(cfg.alpha_range[1])
    alpha = np.exp(rng.uniform(log_lo, log_hi, size=(k, 2)))
    while True:
        bad = np.all(alpha > cfg.alpha_reject_above, axis=1)
        if not bad.any():
            break
        alpha[bad] = np.exp(rng.uniform(log_lo, log_hi, size=(int(bad.sum()), 2)))
    return SurfacePoints(
        position=pos, normal=n, tangent=tangent,
        rho_d=rng.uniform(*cfg.rho_d_range, size=k), rho_s=rng.uniform(*cfg.rho_s_range, size=k),
        alpha_x=alpha[:, 0], alpha_y=alpha[:, 1],
    )


def facing_camera(points: SurfacePoints, theta: np.ndarray, camera_center: np.ndarray) -> np.ndarray:
    """``(k, m)`` bool: does point i face the camera (n . w_o > 0) when turned by ``theta[i, j]``?"""
    R = rotation_z(theta)                                   # (k, m, 3, 3)
    x = np.einsum("kmij,kj->kmi", R, points.position)
    n = np.einsum("kmij,kj->kmi", R, points.normal)
    return np.einsum("kmi,kmi->km", n, camera_center - x) > 0


def sample_training_batch(rig: Rig, k: int, rng: np.random.Generator, cfg: SamplingConfig = SamplingConfig(),
                          out: np.ndarray | None = None) -> TrainingBatch:
    """Draw ``k`` points and two visible turntable angles each, and render both lumitexels.

    ``out`` may be a preallocated ``(2k, 1, L)`` float32 buffer for the renderer.
    """
    cam = rig.camera.center
    chosen_pts: list[SurfacePoints] = []
    chosen_theta: list[np.ndarray] = []
    need = k
    while need > 0:
        pts = sample_points(rng, need, rig, cfg)
        cand = rng.uniform(0.0, 2 * np.pi, size=(need, cfg.angle_candidates))
        vis = facing_camera(pts, cand, cam)
        # random order of the candidates, visible ones first: the first two are a random visible pair
        order = np.argsort(~vis + rng.uniform(0, 0.5, size=vis.shape), axis=1)
        ok = vis.sum(axis=1) >= 2
        idx = np.flatnonzero(ok)
        chosen_pts.append(pts.take(idx))
        chosen_theta.append(np.take_along_axis(cand, order[:, :2], axis=1)[idx])
        need -= len(idx)
    points = _concat(chosen_pts)
    theta = np.concatenate(chosen_theta)
    both = _concat([points, points])
    lum = render_lumitexels(both, rig, np.concatenate([theta[:, 0], theta[:, 1]]), out=out)
    if lum.ndim == 3:
        lum = lum[:, 0]
    lum = np.stack([lum[:k], lum[k:]], axis=1)
    if cfg.noise_sigma > 0:
        lum = lum * rng.normal(1.0, cfg.noise_sigma, size=lum.shape).astype(np.float32)
    view_spec = np.stack([np.cos(theta), np.sin(theta)], -1).astype(np.float32)
    return TrainingBatch(lum, theta, view_spec, points)


def _concat(parts: list[SurfacePoints]) -> SurfacePoints:
    fields = ("position", "normal", "tangent", "rho_d", "rho_s", "alpha_x", "alpha_y")
    return SurfacePoints(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))
