"""Photometric stereo with the six faces of the LED box as light sources.

A Lambertian point with normal ``n`` under face ``f`` measures
``b_f = rho_d / pi * sum_{l in f, n . w_l > 0} E_l Psi_l (n . w_l) / r_l^2 = rho_d / pi * n . L_f(n)``,
where ``L_f(n) = sum E_l Psi_l w_l / r_l^2`` over the face's LEDs above the point's horizon. For a
fixed horizon set this is linear in ``g = rho_d / pi * n``: the solver starts from all LEDs, solves
least squares for ``g``, recomputes each face's vector with the LEDs above the new normal's horizon,
and repeats (a fixed-point iteration that is exact for Lambertian points at convergence).
Specular highlights and shadows are not modelled: this is the baseline, not the method.

The LEDs are aggregated into blocks (centroid, summed intensity) to bound the cost.
"""

from __future__ import annotations

import numpy as np

from lumimvs.rig import Rig
from lumimvs.rig.layout import FACES


def led_blocks(rig: Rig, per_side: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Aggregate each face's ``n x n`` LEDs into ``per_side x per_side`` blocks (8: 80 mm blocks on the
    paper rig; normals within 0.02 deg median of 16 x 16 blocks, 5 x faster).

    Returns positions ``(B, 3)``, normals ``(B, 3)``, intensities ``(B,)`` and face index ``(B,)``.
    """
    layout = rig.leds.layout
    n = layout.leds_per_side
    b = max(1, n // per_side)
    r, c = layout.pixel_of_led()
    face = layout.face_index()
    key = face * 10**6 + (r % n // b) * 1000 + (c % n // b)
    _, blk, counts = np.unique(key, return_inverse=True, return_counts=True)
    blk = blk.reshape(-1)
    e = rig.leds.intensities
    pos = np.zeros((len(counts), 3))
    np.add.at(pos, blk, rig.leds.positions * e[:, None])
    inten = np.bincount(blk, weights=e)
    pos /= inten[:, None]
    nrm = np.zeros((len(counts), 3))
    nrm[blk] = rig.leds.normals
    fblk = np.zeros(len(counts), int)
    fblk[blk] = face
    return pos, nrm, inten, fblk


def _block_geometry(rig: Rig, x: np.ndarray, blocks) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions ``(p, B, 3)`` from points ``x (p, 3)`` to the LED blocks and the blocks'
    irradiance weights ``E Psi / r^2`` ``(p, B)`` (without the horizon test)."""
    pos, nrm, e, _ = blocks
    d = pos[None] - x[:, None]
    r2 = np.sum(d * d, axis=2)
    w = d / np.sqrt(r2)[..., None]
    return w, e * rig.leds.profile(np.maximum(0.0, -np.einsum("pbk,bk->pb", w, nrm))) / r2


def _face_vectors(w: np.ndarray, weight: np.ndarray, onehot: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
    """``(p, 6, 3)`` from :func:`_block_geometry`; with ``normals`` only blocks above the horizon count."""
    if normals is not None:
        weight = weight * (np.einsum("pbk,pk->pb", w, normals) > 0)
    # sum over each face's blocks as one matrix product (a three-operand einsum loops naively)
    return np.swapaxes((weight[:, :, None] * w).transpose(0, 2, 1) @ onehot, 1, 2)


def _onehot(blocks) -> np.ndarray:
    return (blocks[3][:, None] == np.arange(len(FACES))[None]).astype(np.float64)   # (B, 6)


def face_light_vectors(rig: Rig, points_world: np.ndarray, normals: np.ndarray | None = None,
                       blocks=None, chunk: int = 2048) -> np.ndarray:
    """``(P, 6, 3)`` lighting vectors ``L_f`` of the six faces at world points ``(P, 3)``.

    With ``normals``, only LEDs above each point's horizon count (``L_f(n)``).
    """
    blocks = blocks if blocks is not None else led_blocks(rig)
    onehot = _onehot(blocks)
    out = np.zeros((len(points_world), len(FACES), 3))
    for s in range(0, len(points_world), chunk):
        w, weight = _block_geometry(rig, points_world[s:s + chunk], blocks)
        out[s:s + chunk] = _face_vectors(w, weight, onehot, None if normals is None else normals[s:s + chunk])
    return out


def _least_squares(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per point: ``argmin_g |L g - b|`` for ``L (P, 6, 3)``, ``b (P, 6)``."""
    AtA = np.einsum("pfi,pfj->pij", L, L) + 1e-18 * np.eye(3)
    return np.linalg.solve(AtA, np.einsum("pfi,pf->pi", L, b)[..., None])[..., 0]


def solve_albedo_normal(rig: Rig, b: np.ndarray, points_world: np.ndarray, iterations: int = 4,
                        blocks=None, chunk: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel photometric stereo.

    Args:
        b: ``(P, 6, C)`` radiance of each pixel under each face (``FACES`` order).
        points_world: ``(P, 3)`` the points (or a nominal point on each pixel's ray).

    Returns:
        diffuse albedo ``(P, C)`` and unit normals ``(P, 3)`` (world frame).
    """
    blocks = blocks if blocks is not None else led_blocks(rig)
    onehot = _onehot(blocks)
    grey = b.mean(axis=2)
    n = np.zeros((len(b), 3))
    L = np.zeros((len(b), len(FACES), 3))
    for s in range(0, len(b), chunk):  # per chunk, so that the block geometry is computed once
        sl = slice(s, s + chunk)
        w, weight = _block_geometry(rig, points_world[sl], blocks)
        Lc, nc = _face_vectors(w, weight, onehot, None), None
        for _ in range(iterations):
            g = _least_squares(Lc, grey[sl])
            nc = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-30)
            Lc = _face_vectors(w, weight, onehot, nc)
        n[sl], L[sl] = nc, Lc
    shade = np.einsum("pfk,pk->pf", L, n)                         # (P, 6) = pi b / rho
    rho = np.pi * np.einsum("pf,pfc->pc", shade, b) / np.maximum(np.sum(shade * shade, axis=1), 1e-30)[:, None]
    return np.maximum(rho, 0.0), n
