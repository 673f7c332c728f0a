"""Training samples for a DiLiGenT-MV object (paper, "Implementation Details", 2nd paragraph).

DiLiGenT-MV has no programmable lighting: every view is photographed under 96 calibrated
directional lights fixed to the camera. A sample is a random surface point (position in the box
around the object's bounding sphere estimated from the masks, normal on the sphere, GGX material
drawn like the lightstage's, ``lumimvs.render.sampling.sample_points``) seen from two of the
dataset's views where it faces the camera. Per view it is turned into that view's camera frame
with the calibrated ``Rc_i, Tc_i`` and lit by that view's lights: the raw photo value of light
``l`` and colour channel ``c`` is ``E_lc f(w_l, w_o) max(0, n . w_l)``; the reader divides every
photo by its light's intensity, so the sample is ``f(w_l, w_o) max(0, n . w_l)`` (the intensities
cancel exactly; saturated pixels, where they would not, are not modelled). The view
specification is ``[cos theta_i, sin theta_i]`` with the turntable angle from the camera poses.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np
import torch

from lumimvs.datasets.diligent_mv import DiligentObject
from lumimvs.datasets.diligent_synth import directional_radiance
from lumimvs.errors import LumimvsError
from lumimvs.model.loss import e1_loss
from lumimvs.model.network import FeatureNet
from lumimvs.render.sampling import SamplingConfig, sample_points

EVAL_SEED = 20211011
EVAL_STREAM = 0xD1E7  # second word of the held-out seed sequence (training uses another)
#: Light counts of the paper's sweep (fig:curve, fig:4lights); any 1..96 is accepted.
SWEEP_LIGHTS = (96, 48, 24, 12, 8, 4)


def light_subset(light_dirs: np.ndarray, n: int) -> np.ndarray:
    """A fixed, documented subset of ``n`` lights: sorted 0-based indices.

    Greedy farthest-point selection on the light directions (of view 1): start with the light
    closest to the viewing axis, then repeatedly add the light whose smallest angle to the chosen
    ones is largest (ties: the lower index). ``n = len(light_dirs)`` gives all lights.
    """
    d = np.asarray(light_dirs, dtype=np.float64)
    L = len(d)
    if not 1 <= n <= L:
        raise LumimvsError(f"--lights {n}: need 1..{L}")
    if n == L:
        return np.arange(L)
    chosen = [int(np.argmax(-d[:, 2]))]  # OpenCV frame: the axis towards the camera is -z
    best = d @ d[chosen[0]]              # cosine to the nearest chosen light
    while len(chosen) < n:
        j = int(np.argmin(best))
        chosen.append(j)
        best = np.maximum(best, d @ d[j])
    return np.sort(np.array(chosen))


@dataclass
class DiligentSetup:
    """What training needs from a dataset object: cameras, lights, view specifications, extent."""

    R: np.ndarray            # (V, 3, 3) cam_from_object
    t: np.ndarray            # (V, 3)
    light_dirs: np.ndarray   # (V, n, 3) OpenCV camera frame, the chosen lights
    intensities: np.ndarray  # (V, n, 3)
    view_spec: np.ndarray    # (V, 2)
    bounds: np.ndarray       # (2, 3) mm, object frame: the box around the object's sphere from the masks
    lights: np.ndarray       # (n,) 0-based indices into the dataset's 96 lights

    @classmethod
    def from_object(cls, obj: DiligentObject, n_lights: int = 96) -> DiligentSetup:
        from lumimvs.datasets.reconstruct import object_sphere

        idx = light_subset(obj.views[0].light_dirs, n_lights)
        # the positions' extent comes from the masks, not from the ground-truth mesh, so that
        # nothing of the evaluation's reference enters training
        c, r = object_sphere(obj, [obj.mask(v) for v in range(obj.num_views)])
        return cls(np.stack([v.R for v in obj.views]), np.stack([v.t for v in obj.views]),
                   np.stack([v.light_dirs[idx] for v in obj.views]),
                   np.stack([v.light_intensities[idx] for v in obj.views]),
                   obj.view_specs(), np.stack([c - r, c + r]), idx)

    @property
    def centers(self) -> np.ndarray:
        return -np.einsum("vji,vj->vi", self.R, self.t)

    def fingerprint(self) -> str:
        """Hash of the cameras, lights and extent (rounded to 1e-9), to refuse resuming on other data."""
        h = hashlib.sha256()
        for a in (self.R, self.t, self.light_dirs, self.intensities, self.bounds):
            h.update(np.round(np.asarray(a, dtype=np.float64), 9).tobytes())
        h.update(self.lights.astype(np.int64).tobytes())
        return h.hexdigest()[:16]


@dataclass
class DiligentBatch:
    x: np.ndarray       # (k, 2, n) float32 measurements (divided by the light intensities)
    view_spec: np.ndarray  # (k, 2, 2) float32
    views: np.ndarray   # (k, 2) view indices
    channel: np.ndarray  # (k,) colour channel


def sample_diligent_batch(setup: DiligentSetup, k: int, rng: np.random.Generator,
                          sampling: SamplingConfig | None = None) -> DiligentBatch:
    """``k`` random points, each seen from two of the dataset's views (facing the camera in both)."""
    sampling = sampling or SamplingConfig(working_volume=tuple(map(tuple, setup.bounds)))
    V = len(setup.R)
    centers = setup.centers
    pts_list, views_list, need = [], [], k
    while need > 0:
        pts = sample_points(rng, need, None, sampling)
        vis = np.einsum("pk,vpk->pv", pts.normal, centers[:, None, :] - pts.position[None]) > 0
        order = np.argsort(~vis + rng.uniform(0, 0.5, size=vis.shape), axis=1)  # visible first, random order
        ok = np.flatnonzero(vis.sum(1) >= 2)
        pts_list.append(pts.take(ok))
        views_list.append(order[ok, :2])
        need -= len(ok)
    fields = ("position", "normal", "tangent", "rho_d", "rho_s", "alpha_x", "alpha_y")
    P = type(pts_list[0])(*(np.concatenate([getattr(p, f) for p in pts_list]) for f in fields))
    views = np.concatenate(views_list)
    channel = rng.integers(0, 3, size=k)
    n = setup.light_dirs.shape[1]
    x = np.empty((k, 2, n), np.float32)
    for j in range(2):
        for v in range(V):
            sel = np.flatnonzero(views[:, j] == v)
            if not len(sel):
                continue
            R, t = setup.R[v], setup.t[v]
            p_c = P.position[sel] @ R.T + t
            wo = -p_c / np.linalg.norm(p_c, axis=1, keepdims=True)
            rad = directional_radiance(P.normal[sel] @ R.T, P.tangent[sel] @ R.T, wo, P.rho_d[sel, None],
                                       P.rho_s[sel], P.alpha_x[sel], P.alpha_y[sel], setup.light_dirs[v])[..., 0]
            # the raw photo value is E_lc * rad; the reader divides it by E_lc, so the network sees rad
            x[sel, j] = rad
    return DiligentBatch(x, setup.view_spec[views].astype(np.float32), views, channel)


def input_median(setup: DiligentSetup, n: int = 4000) -> float:
    """Median over training samples of the mean measurement over the lights.

    Saved in the model card; ``lumimvs diligent reconstruct`` scales the photos so that their own
    median (over the object's pixels and colour channels) matches it, since the intensity-sensitive
    branch has only seen values of this range and photos carry an unknown exposure.
    """
    b = sample_diligent_batch(setup, n, np.random.default_rng([EVAL_SEED, EVAL_STREAM, 1]))
    return float(np.median(b.x.mean(axis=2)))


def heldout_loss(net: FeatureNet, setup: DiligentSetup, n_batches: int, k: int, device) -> dict[str, float]:
    """Mean L_main over a fixed seeded set of this dataset's samples (no training noise)."""
    rng = np.random.default_rng([EVAL_SEED, EVAL_STREAM])
    was = net.training
    net.eval()
    losses = []
    try:
        with torch.no_grad():
            for _ in range(n_batches):
                b = sample_diligent_batch(setup, k, rng)
                h = net(torch.from_numpy(b.x).to(device), torch.from_numpy(b.view_spec).to(device))
                losses.append(float(e1_loss(h[:, 0], h[:, 1])))
    finally:
        net.train(was)
    arr = np.array(losses)
    stderr = float(arr.std(ddof=1) / math.sqrt(len(arr))) if len(arr) > 1 else float("nan")
    return {"l_main": float(arr.mean()), "stderr": stderr, "k": int(k), "batches": int(n_batches), "seed": EVAL_SEED}
