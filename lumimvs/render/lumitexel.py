"""Lumitexels (Eq. 1-3): the response of surface points to every LED of a rig, one LED at a time.

Three implementations of one formula, each for any registered BRDF (``brdf.py``; default GGX):

* ``render_lumitexels_reference`` (``reference.py``): float64, a loop over points; the definition.
* ``backend="numba"``: the BRDF's fused float32 CPU kernel (``kernels.py``), for training and simulation.
* ``backend="torch"``: the same formula as eager PyTorch on whatever device the caller picks
  (CUDA on a GPU machine), chunked over points to bound memory.

The object is turned by the turntable angle ``theta`` (the point and its frame rotate, camera and
LEDs stay fixed). Output: ``(P, L)`` for grey ``rho_d (P,)``, ``(P, C, L)`` for ``rho_d (P, C)``.
Each takes an optional per-point ``fresnel`` (``lumimvs.render.fresnel.Fresnel``; default the
paper's Schlick at F0 = 0.04).
"""

from __future__ import annotations

import numpy as np

from lumimvs.render.brdf import DEFAULT_BRDF, get_brdf
from lumimvs.render.fresnel import Fresnel
from lumimvs.render.kernels import PSI_COSINE, PSI_POWER, PSI_TABLE
from lumimvs.render.points import SurfacePoints
from lumimvs.render.reference import render_lumitexels_reference
from lumimvs.rig.rig import Rig

__all__ = ["render_diffuse_specular", "render_lumitexels", "render_lumitexels_reference", "render_lumitexels_torch", "SurfacePoints"]


def _f32(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


class _RigCache:
    """Per-rig float32 LED arrays, built once per content of the rig's LEDs.

    ``LedArray`` is mutable (a recalibration may scale ``intensities`` in place), so a hit is
    checked against the float64 arrays it was built from, not only the object's identity: an
    edited rig gets fresh arrays instead of stale ones (~0.2 ms for the paper rig's 24,576 LEDs).
    """

    def __init__(self):
        self._cache: dict[int, tuple] = {}

    def get(self, rig: Rig):
        leds = rig.leds
        key = id(leds)
        hit = self._cache.get(key)
        if hit is None or hit[0] is not leds or hit[1] != leds.profile or not all(
                a.shape == b.shape and np.array_equal(a, b)
                for a, b in zip(hit[2], (leds.positions, leds.normals, leds.intensities))):
            prof = leds.profile
            mode = {"cosine": PSI_COSINE, "cosine_power": PSI_POWER, "table": PSI_TABLE}[prof.kind]
            table = prof.resampled_on_cos() if mode == PSI_TABLE else np.zeros(2, np.float32)
            src = (leds.positions.copy(), leds.normals.copy(), leds.intensities.copy())
            hit = (leds, prof, src, leds.soa(), mode, np.float32(prof.exponent), table)
            if len(self._cache) > 16:  # rigs made and dropped in a loop (tests, sweeps)
                self._cache.clear()
            self._cache[key] = hit
        return hit[3:]


rig_cache = _RigCache()


def render_lumitexels(points: SurfacePoints, rig: Rig, theta, *, backend: str = "numba",
                      visibility=None, out: np.ndarray | None = None, fresnel: Fresnel | None = None,
                      brdf: str = DEFAULT_BRDF):
    """Lumitexels of object-frame ``points`` at turntable angle(s) ``theta`` (scalar or ``(P,)``).

    Args:
        backend: ``"numba"`` (fast CPU, float32), ``"torch"`` (eager torch, CPU), or
            ``"reference"`` (float64, slow).
        visibility: optional ``(P, L)`` factor (0 = LED hidden from the point).
        out: optional preallocated ``(P, C, L)`` float32 output (numba backend).
        fresnel: per-point Fresnel (``None``: Schlick at F0 = 0.04 everywhere).
        brdf: the registered BRDF of the points' materials (``lumimvs.render.brdf``).

    Returns:
        float32 (float64 for the reference) ``(P, L)`` if ``rho_d`` is ``(P,)``, else ``(P, C, L)``.
    """
    grey = np.asarray(points.rho_d).ndim == 1
    if backend == "reference":
        res = render_lumitexels_reference(points, rig, theta, visibility, fresnel=fresnel, brdf=brdf)
    elif backend == "torch":
        res = render_lumitexels_torch(points, rig, theta, visibility=visibility, fresnel=fresnel, brdf=brdf).numpy()
    elif backend == "numba":
        res = _render_numba(points, rig, theta, visibility, out, fresnel=fresnel, brdf=brdf)
    else:
        raise ValueError(f"unknown backend {backend!r}; use numba, torch or reference")
    return res[:, 0] if grey else res


def render_diffuse_specular(points: SurfacePoints, rig: Rig, theta, visibility=None, visibility_cells=None,
                            out: np.ndarray | None = None, fresnel: Fresnel | None = None,
                            brdf: str = DEFAULT_BRDF) -> np.ndarray:
    """``(P, 2, L)`` float32: per LED the diffuse response per unit ``rho_d / pi`` and the specular
    response, so that the lumitexel of channel c is ``rho_d[:, c] / pi * out[:, 0] + out[:, 1]``.

    For the simulator: photos of RGB points need two pattern products per point instead of three.
    ``visibility_cells`` (``(L,)`` ints): ``visibility`` is ``(P, n_cells)``, one value per LED cell
    (the simulator's shadow rays), read by each LED through its cell index. ``out``: a C-contiguous
    float32 ``(P, 2, L)`` array to write into (a caller rendering chunk after chunk reuses one).
    """
    return _render_numba(points, rig, theta, visibility, out, split=True, visibility_cells=visibility_cells,
                         fresnel=fresnel, brdf=brdf)


def _render_numba(points, rig, theta, visibility, out, split=False, visibility_cells=None, fresnel=None,
                  brdf=DEFAULT_BRDF):
    soa, mode, exponent, table = rig_cache.get(rig)
    world = points.rotated(theta)
    rho_d = _f32(points.rho_d_channels)
    shape = (len(points), 2 if split else rho_d.shape[1], rig.n_leds)
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif out.shape != shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous float32 array of shape {shape}")
    cells = np.zeros(0, np.int64)
    if visibility_cells is not None:
        cells = np.ascontiguousarray(visibility_cells, dtype=np.int64)
        if cells.shape != (rig.n_leds,) or visibility is None:
            raise ValueError(f"visibility_cells must have shape {(rig.n_leds,)} and come with a visibility")
    if visibility is None:
        vis = np.zeros((0, 0), np.float32)
    else:
        vis = np.ascontiguousarray(visibility, dtype=np.float32)
        n_vis = rig.n_leds if visibility_cells is None else int(cells.max()) + 1
        if vis.shape[0] != len(points) or vis.shape[1] < n_vis or (visibility_cells is None and vis.shape[1] != n_vis):
            raise ValueError(f"visibility must have shape {(len(points), n_vis)}, got {vis.shape}")
    model = get_brdf(brdf)
    prm = model.kernel_params(points, fresnel)
    if len(points):
        model.kernel_for(prm)(
            _f32(world.position), _f32(world.normal), _f32(world.tangent), rho_d, prm, _f32(rig.camera.center),
            soa["px"], soa["py"], soa["pz"], soa["nx"], soa["ny"], soa["nz"], soa["e"], mode, exponent, table, vis, cells, split, out)
    return out


def render_lumitexels_torch(points: SurfacePoints, rig: Rig, theta, *, device=None, visibility=None,
                            chunk_evals: int = 2**24, fresnel: Fresnel | None = None, brdf: str = DEFAULT_BRDF):
    """Eager-PyTorch float32 lumitexels ``(P, C, L)`` on ``device`` (default: CPU).

    The straightforward tensor version of the formula (no fusion): the CUDA path, and the eager
    baseline of ``benchmarks/render_throughput.py``. Points are processed in chunks of at most
    ``chunk_evals`` point-LED pairs so memory stays bounded.
    """
    import torch

    model = get_brdf(brdf)
    params = model.point_params(points, fresnel)
    dev = torch.device(device) if device is not None else torch.device("cpu")
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=dev)  # noqa: E731
    world = points.rotated(theta)
    led_pos, led_nrm, led_e = t(rig.leds.positions), t(rig.leds.normals), t(rig.leds.intensities)
    cam = t(rig.camera.center)
    rho_d = t(points.rho_d_channels)
    P, C, L = len(points), rho_d.shape[1], rig.n_leds
    out = torch.empty((P, C, L), dtype=torch.float32, device=dev)
    step = max(1, chunk_evals // max(L, 1))
    prof = rig.leds.profile
    for s in range(0, P, step):
        sl = slice(s, min(P, s + step))
        x, n, tg = t(world.position[sl]), t(world.normal[sl]), t(world.tangent[sl])
        frame = torch.stack([tg, torch.cross(n, tg, dim=-1), n], dim=1)  # (p, 3 local axes, 3 world)
        to_led = led_pos[None] - x[:, None]                              # (p, L, 3)
        r2 = (to_led * to_led).sum(-1)
        wi = to_led / r2.sqrt()[..., None]
        wo = cam - x
        wo = wo / wo.norm(dim=-1, keepdim=True)
        cos_l = (-(wi * led_nrm[None]).sum(-1)).clamp(min=0)
        if prof.kind == "cosine":
            emission = cos_l
        elif prof.kind == "cosine_power":
            emission = cos_l**prof.exponent
        else:
            emission = torch.as_tensor(prof(cos_l.cpu().numpy()), dtype=torch.float32, device=dev)
        wi_local = torch.einsum("pkj,plj->plk", frame, wi)
        wo_local = torch.einsum("pkj,pj->pk", frame, wo)[:, None, :].expand_as(wi_local)
        cos_i = wi_local[..., 2].clamp(min=0)
        geo = led_e * emission * cos_i / r2                              # (p, L)
        own = {name: t(v[sl])[:, None] for name, v in params.items()}
        for c in range(C):
            out[sl, c] = geo * model.eval(wi_local, wo_local, {"rho_d": rho_d[sl, c, None], **own})
    if visibility is not None:
        out *= torch.as_tensor(np.asarray(visibility), dtype=torch.float32, device=dev)[:, None, :]
    return out
