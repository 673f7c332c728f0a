"""Synthetic scenes for the MVS tests: textured planes and spheres rendered analytically."""

import numpy as np
import torch

from lumimvs.rig import Camera


class Texture:
    """C-channel texture of a 3D point: per channel a sum of random sinusoids (values ~ [0, 1])."""

    def __init__(self, rng, channels=4, terms=6, period=(12.0, 30.0)):
        d = rng.normal(size=(channels, terms, 3))
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        self.k = d * (2 * np.pi / rng.uniform(*period, size=(channels, terms, 1)))
        self.phase = rng.uniform(0, 2 * np.pi, size=(channels, terms))
        self.amp = rng.uniform(0.5, 1.0, size=(channels, terms))

    def __call__(self, X):  # (..., 3) -> (..., C)
        arg = np.einsum("...i,cti->...ct", X, self.k) + self.phase
        return 0.5 + 0.5 * (self.amp * np.sin(arg)).sum(-1) / self.amp.sum(-1)


def look_at(eye, target, up=(0.0, -1.0, 0.0)):
    return Camera.look_at(eye, target, up)


def pixel_grid(W, H):
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    return u, v


def render(K, cam_from_object, W, H, intersect, texture):
    """Analytic render: ``intersect(origin, dirs) -> (t, normal_obj, hit)`` in the object frame.

    Returns image (C, H, W) float32 tensor, depth (H, W) (camera z, 0 on miss), normal (3, H, W)
    in the camera frame, hit mask (H, W).
    """
    u, v = pixel_grid(W, H)
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    obj_from_cam = np.linalg.inv(cam_from_object)
    dirs = rays_cam @ obj_from_cam[:3, :3].T
    origin = obj_from_cam[:3, 3]
    t, n_obj, hit = intersect(origin, dirs)
    X = origin + t[..., None] * dirs
    img = texture(X)  # (H, W, C)
    img[~hit] = 0.0
    depth = np.where(hit, t, 0.0)  # rays have z = 1 in the camera: t is the camera depth
    n_cam = n_obj @ cam_from_object[:3, :3].T
    n_cam[~hit] = 0
    return (torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).float(), depth,
            n_cam.transpose(2, 0, 1), hit)


def plane_intersector(n, d):
    """Plane ``n . X = d`` (object frame); the normal returned faces the ray origin."""
    n = np.asarray(n, float) / np.linalg.norm(n)

    def f(o, dirs):
        den = dirs @ n
        t = (d - o @ n) / np.where(np.abs(den) > 1e-12, den, 1e-12)
        hit = t > 0
        nn = np.broadcast_to(np.where((o @ n - d) > 0, n, -n), dirs.shape).copy()
        return t, nn, hit

    return f


def sphere_intersector(c, r):
    c = np.asarray(c, float)

    def f(o, dirs):
        oc = o - c
        a = (dirs * dirs).sum(-1)
        b = 2 * (dirs @ oc)
        cc = oc @ oc - r * r
        disc = b * b - 4 * a * cc
        hit = disc > 0
        t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        hit &= t > 0
        X = o + t[..., None] * dirs
        n = (X - c) / r
        return t, n, hit

    return f


def sphere_samples(center, radius, n=200_000):
    """Fibonacci samples ``(n, 3)`` and unit normals on a sphere."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5 ** 0.5) * i
    d = np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], -1)
    return np.asarray(center) + radius * d, d


def visible_count(points, normals, cams_from_object, max_angle_deg=80.0):
    """Number of cameras that see each sample of a convex object at less than ``max_angle_deg``."""
    count = np.zeros(len(points), int)
    for T in cams_from_object:
        c = np.linalg.inv(T)[:3, 3]
        v = c - points
        count += ((v * normals).sum(-1) / np.linalg.norm(v, axis=1)) > np.cos(np.radians(max_angle_deg))
    return count


def backproject(depth, K, cam_from_object):
    """Object-frame points ``(N, 3)`` of the pixels with depth > 0."""
    d = np.asarray(depth)
    v, u = np.nonzero(d > 0)
    z = d[v, u]
    X = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
    T = np.asarray(cam_from_object)
    return (X - T[:3, 3]) @ T[:3, :3]


def plane_scene(normal, W=64, H=48):
    """Five cameras around a textured 4-channel plane through (0, 0, 500) with ``normal``.

    Returns ``(K, cams, views)``; ``views[i] = render(...)`` of camera i (image, depth, normal).
    """
    K = np.array([[100.0, 0, (W - 1) / 2], [0, 100.0, (H - 1) / 2], [0, 0, 1]])
    target = np.array([0.0, 0.0, 500.0])
    eyes = [(0, 0, 0), (-90, 0, 0), (90, 0, 0), (0, -90, 0), (0, 90, 0)]
    cams = [look_at(np.array(e, float), target) for e in eyes]
    tex = Texture(np.random.default_rng(0), 4, period=(20, 50))
    n = np.array(normal, float) / np.linalg.norm(normal)
    return K, cams, [render(K, c, W, H, plane_intersector(n, n @ target), tex) for c in cams]


def turntable_sphere_scene(num_views=24, period=(15.0, 40.0)):
    """A 4-channel textured sphere (r = 50 mm) seen by ``num_views`` turntable views of the paper
    rig at 128 x 94 pixels (texture periods ``period`` mm): ``{"K", "cams", "views", "center",
    "radius", "width", "height"}``, ``views[i] = render(...)`` of camera i."""
    from lumimvs.rig import Turntable, get_preset

    rig = get_preset("lightstage-paper", scale=0.125)
    cam = rig.camera.scaled(0.25)
    tt = Turntable.uniform(num_views)
    cams = [cam.cam_from_world @ tt.world_from_object(i) for i in range(num_views)]
    tex = Texture(np.random.default_rng(0), 4, period=period)
    center, radius = np.array([0.0, 0.0, 45.0]), 50.0
    views = [render(cam.K, T, cam.width, cam.height, sphere_intersector(center, radius), tex) for T in cams]
    return {"K": cam.K, "cams": cams, "views": views, "center": center, "radius": radius, "width": cam.width,
            "height": cam.height}
