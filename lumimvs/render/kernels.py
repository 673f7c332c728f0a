"""Fused float32 CPU kernels for lumitexels (numba), the fast path of the renderer.

The inner loop over LEDs is branch-free and reads the LEDs as per-axis arrays (structure of
arrays), so LLVM vectorises it; the loop over points runs in parallel threads. The kernel is one
template (``make_lumitexel_kernel``) into which a BRDF (``lumimvs.render.brdf``) inlines its
per-point setup and per-LED lobe; the Lambertian term ``rho_d / pi`` is the template's, so that
the split diffuse / specular output holds for every BRDF.

GGX's functions are here (``ggx_point``, ``ggx_lobe``, ``ggx_post``): the algebra of
``lumimvs.render.ggx`` with the ``cos_i`` of the rendering equation cancelled against the
``1 / (4 cos_i cos_o)`` of the specular term:

    c = E Psi / r^2 * (rho_d / pi * cos_i + rho_s D F G1(w_i) G1(w_o) / (4 cos_o))

F is Schlick's with a per-point F0; a point with an exact Fresnel (a complex IOR,
``lumimvs.render.fresnel``) is rendered with F0 = 1 (Schlick's is then exactly 1) and its
specular terms multiplied by the exact F in a second pass, so the first pass stays the one
vectorised loop per emission profile. The second pass also gives a coated point's diffuse term
its coat's transmittance (``lumimvs.render.coat``); points with height-correlated masking take
a kernel of their own whose second pass also applies ``G2`` (``ggx_post_masked``).
"""

from __future__ import annotations

import math
import types

import numba as nb
import numpy as np

import lumimvs.numba_setup  # noqa: F401  (the threading layer, before any kernel runs)
from lumimvs.render.ggx import F0_DIELECTRIC

PSI_COSINE, PSI_POWER, PSI_TABLE = 0, 1, 2
_FASTMATH = {"contract", "arcp", "reassoc", "nsz"}  # no nnan/ninf/afn: inputs are guarded, and approximate functions buy nothing here
_INV_PI = 1.0 / math.pi


@nb.njit(inline="always", fastmath=_FASTMATH, cache=True)
def _table(c, table):
    x = c * np.float32(len(table) - 1)
    i = min(int(x), len(table) - 2)
    fr = x - np.float32(i)
    return table[i] * (np.float32(1.0) - fr) + table[i + 1] * fr


@nb.njit(inline="always", fastmath=_FASTMATH, cache=True)
def _to_led(l, px, py, pz, tx, ty, tz, bx, by, bz, nx, ny, nz, lx, ly, lz):
    """World direction to LED ``l``, its local coordinates and ``r^2``."""
    dx, dy, dz = lx[l] - px, ly[l] - py, lz[l] - pz
    r2 = dx * dx + dy * dy + dz * dz
    ir = np.float32(1.0) / math.sqrt(r2)
    wx, wy, wz = dx * ir, dy * ir, dz * ir
    return wx, wy, wz, wx * tx + wy * ty + wz * tz, wx * bx + wy * by + wz * bz, wx * nx + wy * ny + wz * nz, r2


@nb.njit(inline="always", fastmath=_FASTMATH, cache=True)
def _half(ui, vi, ci, uo, vo, co):
    """Local unit half vector of the light and view directions, and ``cos_d = w_i . h`` in [0, 1]."""
    one, zero = np.float32(1.0), np.float32(0.0)
    hu, hv, hc = ui + uo, vi + vo, ci + co
    ih = one / math.sqrt(max(hu * hu + hv * hv + hc * hc, np.float32(1e-12)))
    hu, hv, hc = hu * ih, hv * ih, hc * ih
    return hu, hv, hc, min(max(ui * hu + vi * hv + ci * hc, zero), one)


@nb.njit(inline="always", fastmath=_FASTMATH, cache=True)
def _geometry(l, px, py, pz, tx, ty, tz, bx, by, bz, nx, ny, nz, uo, vo, co, lx, ly, lz, lnx, lny, lnz, le):
    """One point-LED pair: E / r^2, the emission cosine, the local light direction, cos_i, the half
    vector and cos_d, all that a BRDF's lobe reads."""
    zero = np.float32(0.0)
    wx, wy, wz, ui, vi, ci, r2 = _to_led(l, px, py, pz, tx, ty, tz, bx, by, bz, nx, ny, nz, lx, ly, lz)
    cos_emit = max(-(wx * lnx[l] + wy * lny[l] + wz * lnz[l]), zero)
    cos_i = max(ci, zero)
    hu, hv, hc, cos_d = _half(ui, vi, ci, uo, vo, co)
    return le[l] / r2, cos_emit, ui, vi, ci, cos_i, hu, hv, hc, cos_d


@nb.njit(inline="always", fastmath=_FASTMATH, cache=True)
def ggx_load(prm, p):
    """GGX's roughness ``(alpha_x, alpha_y)`` of point ``p``, read before the view direction."""
    return prm[1][p], prm[2][p]


@nb.njit(inline="always", fastmath=_FASTMATH, cache=True)
def ggx_point(prm, p, ld, uo, vo, co, one, zero):
    """GGX's per-point state from ``prm = (rho_s, alpha_x, alpha_y, f0, ior)`` (``f0`` ``(0,)`` for
    the paper's 0.04, ``ior (P, 5)``: complex IORs ``(eta, k)`` where ``eta > 0`` (the second
    pass), the coat's scale (0: none), 1 for height-correlated masking and 1 where the second pass
    takes Schlick's F with ``f0`` instead of the exact one; or ``(0, 5)``; ``prm[5]`` the coats'
    transmittance rows), its roughness ``ld`` and the local view direction; first whether the
    second pass runs (then F0 = 1). Its code is the paper kernel's: its first pass keeps its bits."""
    rho_s, f0_, ior = prm[0], prm[3], prm[4]
    ax, ay = ld
    g1o = np.float32(2.0) * co / (co + math.sqrt(co * co + ax * ax * uo * uo + ay * ay * vo * vo))
    spec_scale = rho_s[p] * g1o / (np.float32(4.0) * co) * np.float32(_INV_PI) / (ax * ay)
    iax2, iay2, ax2, ay2 = one / (ax * ax), one / (ay * ay), ax * ax, ay * ay
    f0 = np.float32(F0_DIELECTRIC) if f0_.shape[0] == 0 else f0_[p]
    exact = ior.shape[0] != 0 and ior[p, 0] > zero
    if exact:
        f0 = one
    return exact, iax2, iay2, ax2, ay2, spec_scale, f0


@nb.njit(inline="always", fastmath=_FASTMATH, cache=True)
def ggx_lobe(st, ui, vi, ci, cos_i, hu, hv, hc, cos_d):
    """GGX's specular term ``f_s cos_i`` of one LED, Schlick's F0 ``st[6]``."""
    one = np.float32(1.0)
    iax2, iay2, ax2, ay2, spec_scale, f0 = st[1], st[2], st[3], st[4], st[5], st[6]
    q = hu * hu * iax2 + hv * hv * iay2 + hc * hc
    m = one - cos_d
    m2 = m * m
    fres = f0 + (one - f0) * (m2 * m2 * m)
    g1i = np.float32(2.0) * cos_i / (cos_i + math.sqrt(ci * ci + ax2 * ui * ui + ay2 * vi * vi))
    return spec_scale * fres * g1i / (q * q)


@nb.njit(inline="always", fastmath=_FASTMATH, cache=True)
def fresnel_exact(c, eta, k):
    """Float32 ``lumimvs.render.ggx.fresnel_conductor`` at ``cos_d = c`` of complex IOR ``eta + i k``."""
    half, two = np.float32(0.5), np.float32(2.0)
    cos2 = c * c
    sin2 = np.float32(1.0) - cos2
    t1 = eta * eta - k * k - sin2
    a2b2 = math.sqrt(t1 * t1 + np.float32(4.0) * eta * eta * k * k)
    a = math.sqrt(max(half * (a2b2 + t1), np.float32(0.0)))
    s1, s2 = a2b2 + cos2, two * a * c
    rs = (s1 - s2) / (s1 + s2)
    p1, p2 = a2b2 * cos2 + sin2 * sin2, s2 * sin2
    return half * (rs + rs * (p1 - p2) / (p1 + p2))


@nb.njit(inline="always", fastmath=_FASTMATH, cache=True)
def ggx_post_load(prm, p):
    """The complex IOR ``(eta, k)``, the coat's scale and transmittance row, the masking flag, the
    Schlick flag and ``f0`` of a point with a second pass."""
    return prm[4][p, 0], prm[4][p, 1], prm[4][p, 2], prm[5][p], prm[4][p, 3], prm[4][p, 4], prm[3][p]


@nb.njit(inline="always", fastmath=_FASTMATH, cache=True)
def ggx_post(st, pl, ui, vi, ci, uo, vo, co, cos_d):
    """The second pass of a point with an exact Fresnel: the factors of its specular term (its F,
    exact or Schlick's) and, coated, of its diffuse term (the coat's transmittance in and out,
    ``lumimvs.render.coat``)."""
    one, zero = np.float32(1.0), np.float32(0.0)
    fd = one
    if pl[5] > zero:  # Schlick's with the point's f0 (its first pass ran at F0 = 1)
        m = one - cos_d
        m2 = m * m
        fs = pl[6] + (one - pl[6]) * (m2 * m2 * m)
    else:
        fs = fresnel_exact(cos_d, pl[0], pl[1])
    if pl[2] > zero:
        fd = pl[2] * _table(math.sqrt(max(ci, zero)), pl[3]) * _table(math.sqrt(co), pl[3])
    return fs, fd


@nb.njit(inline="always", fastmath=_FASTMATH, cache=True)
def ggx_post_masked(st, pl, ui, vi, ci, uo, vo, co, cos_d):
    """``ggx_post``, and the specular factor ``G2 / (G1(w_i) G1(w_o)) = 1 + Lambda_i Lambda_o / (1 +
    Lambda_i + Lambda_o)`` of a point with height-correlated masking, ``Lambda = (sqrt(1 + x) - 1) /
    2`` written without its cancellation at small ``x``. A kernel of its own
    (``lumitexel_kernel_masked``): inside the paper's kernel this code changes how LLVM compiles
    the first pass, and with it that kernel's bits."""
    fs, fd = ggx_post(st, pl, ui, vi, ci, uo, vo, co, cos_d)
    if pl[4] > np.float32(0.0):
        one, half = np.float32(1.0), np.float32(0.5)
        ax2, ay2 = st[3], st[4]
        xi = (ax2 * ui * ui + ay2 * vi * vi) / max(ci * ci, np.float32(1e-12))
        xo = (ax2 * uo * uo + ay2 * vo * vo) / (co * co)
        lam_i, lam_o = half * xi / (math.sqrt(one + xi) + one), half * xo / (math.sqrt(one + xo) + one)
        fs *= one + lam_i * lam_o / (one + lam_i + lam_o)
    return fs, fd


@nb.njit(inline="always")
def reads_nothing(prm, p):
    """The ``load`` or ``post_load`` of a BRDF that needs none."""
    return np.float32(0.0)


@nb.njit(inline="always")
def unit_factor(st, pl, ui, vi, ci, uo, vo, co, cos_d):
    """The ``post`` of a BRDF without a second pass."""
    return np.float32(1.0), np.float32(1.0)


def _lumitexel_template(pos, nrm, tan, rho_d, prm, cam, lx, ly, lz, lnx, lny, lnz, le, psi_mode, exponent, table,
                        vis, vis_cell, split, out):
    """``out (P, C, L)`` = lumitexels of world-frame points; ``psi_mode`` one of ``PSI_*``;
    ``prm`` the BRDF's per-point parameter arrays (``Brdf.kernel_params``); ``vis`` a ``(P, L)``
    visibility factor, or ``(0, 0)`` for none; with ``vis_cell`` (``(L,)`` int64, else ``(0,)``)
    ``vis`` is ``(P, n_cells)`` and LED ``l`` reads column ``vis_cell[l]``.

    With ``split``, ``out (P, 2, L)`` receives the diffuse part per unit ``rho_d / pi`` and the
    specular part separately (``c = rho_d / pi * out[:, 0] + out[:, 1]``), so a caller that only
    needs patterns' dot products with RGB lumitexels does 2 instead of 3 products per LED.
    The ``brdf_*`` functions are the BRDF's (``make_lumitexel_kernel``).
    """
    n_pts, n_ch, n_led = out.shape
    one, zero = np.float32(1.0), np.float32(0.0)
    for p in nb.prange(n_pts):
        px, py, pz = pos[p, 0], pos[p, 1], pos[p, 2]
        nx, ny, nz = nrm[p, 0], nrm[p, 1], nrm[p, 2]
        tx, ty, tz = tan[p, 0], tan[p, 1], tan[p, 2]
        bx, by, bz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
        ld = brdf_load(prm, p)  # noqa: F821  (the brdf_* are bound by make_lumitexel_kernel)
        ox, oy, oz = cam[0] - px, cam[1] - py, cam[2] - pz
        inv = one / math.sqrt(ox * ox + oy * oy + oz * oz)
        ox, oy, oz = ox * inv, oy * inv, oz * inv
        # view direction in the local frame
        uo, vo, co = ox * tx + oy * ty + oz * tz, ox * bx + oy * by + oz * bz, ox * nx + oy * ny + oz * nz
        if co <= zero:
            out[p, :, :] = zero
            continue
        st = brdf_point(prm, p, ld, uo, vo, co, one, zero)  # noqa: F821
        # per LED: diffuse weight E Psi cos_i / r^2 and specular E Psi f_s cos_i / r^2
        dif = np.empty(n_led, dtype=np.float32)
        spe = np.empty(n_led, dtype=np.float32)
        # one loop per profile: a profile branch inside the loop would stop LLVM vectorising it
        if psi_mode == PSI_COSINE:
            for l in range(n_led):
                g, ce, ui, vi, ci, cos_i, hu, hv, hc, cos_d = _geometry(
                    l, px, py, pz, tx, ty, tz, bx, by, bz, nx, ny, nz, uo, vo, co, lx, ly, lz, lnx, lny, lnz, le)
                g *= ce
                dif[l] = g * cos_i
                spe[l] = g * brdf_lobe(st, ui, vi, ci, cos_i, hu, hv, hc, cos_d)  # noqa: F821
        elif psi_mode == PSI_POWER:
            for l in range(n_led):
                g, ce, ui, vi, ci, cos_i, hu, hv, hc, cos_d = _geometry(
                    l, px, py, pz, tx, ty, tz, bx, by, bz, nx, ny, nz, uo, vo, co, lx, ly, lz, lnx, lny, lnz, le)
                g *= math.exp(exponent * math.log(max(ce, np.float32(1e-30))))
                dif[l] = g * cos_i
                spe[l] = g * brdf_lobe(st, ui, vi, ci, cos_i, hu, hv, hc, cos_d)  # noqa: F821
        else:
            for l in range(n_led):
                g, ce, ui, vi, ci, cos_i, hu, hv, hc, cos_d = _geometry(
                    l, px, py, pz, tx, ty, tz, bx, by, bz, nx, ny, nz, uo, vo, co, lx, ly, lz, lnx, lny, lnz, le)
                g *= _table(ce, table)
                dif[l] = g * cos_i
                spe[l] = g * brdf_lobe(st, ui, vi, ci, cos_i, hu, hv, hc, cos_d)  # noqa: F821
        if st[0]:
            pl = brdf_post_load(prm, p)  # noqa: F821
            for l in range(n_led):
                _, _, _, ui, vi, ci, _ = _to_led(l, px, py, pz, tx, ty, tz, bx, by, bz, nx, ny, nz, lx, ly, lz)
                fs, fd = brdf_post(st, pl, ui, vi, ci, uo, vo, co, _half(ui, vi, ci, uo, vo, co)[3])  # noqa: F821
                spe[l] *= fs
                dif[l] *= fd
        if split:
            for l in range(n_led):
                w = one if vis.shape[0] == 0 else vis[p, l if vis_cell.shape[0] == 0 else vis_cell[l]]
                out[p, 0, l] = dif[l] * w
                out[p, 1, l] = spe[l] * w
            continue
        for c in range(n_ch):
            kd = rho_d[p, c] * np.float32(_INV_PI)
            if vis.shape[0] == 0:
                for l in range(n_led):
                    out[p, c, l] = kd * dif[l] + spe[l]
            else:
                for l in range(n_led):
                    out[p, c, l] = (kd * dif[l] + spe[l]) * vis[p, l if vis_cell.shape[0] == 0 else vis_cell[l]]


def make_lumitexel_kernel(load, point, lobe, post_load, post, name: str, cache: bool = False):
    """The fused lumitexel kernel of a BRDF's numba device functions (``inline="always"``), with
    ``prm`` its ``Brdf.kernel_params`` (a tuple of arrays, ``prm[i][p]`` point ``p``'s):

    * ``load(prm, p) -> ld``: what it reads of point ``p`` before the view direction is known;
    * ``point(prm, p, ld, uo, vo, co, one, zero) -> state``: per point, with the local view
      direction; a flat tuple whose first entry (a bool) asks for the second pass (parfors' array
      analysis fails on a nested one). ``one`` and ``zero`` are the kernel's float32 1 and 0;
    * ``lobe(state, ui, vi, ci, cos_i, hu, hv, hc, cos_d) -> f_s cos_i``: its non-Lambertian term
      per LED (local light direction, ``cos_i = max(ci, 0)``, half vector, ``cos_d = w_i . h``);
    * ``post_load(prm, p) -> pl`` and ``post(state, pl, ui, vi, ci, uo, vo, co, cos_d) -> (f_s,
      f_d)``: factors of that term and of the Lambertian one, applied in a second loop where asked
      (``reads_nothing`` and ``unit_factor`` for none).

    GGX's split into these hooks keeps each of its loads and constants where its hand-fused
    kernel had them, as fast-math reassociation follows the order of the loads: its kernel makes
    the bits it always has. The kernel is the one template compiled with these functions as its
    globals. Only a kernel whose functions live in this file may be ``cache``d: numba's cache is
    invalidated by this file's changes alone.
    """
    glb = dict(_lumitexel_template.__globals__, brdf_load=load, brdf_point=point, brdf_lobe=lobe,
               brdf_post_load=post_load, brdf_post=post)
    fn = types.FunctionType(_lumitexel_template.__code__, glb, f"lumitexel_kernel_{name}")
    fn.__qualname__, fn.__doc__ = fn.__name__, _lumitexel_template.__doc__
    return nb.njit(parallel=True, fastmath=_FASTMATH, cache=cache)(fn)


#: GGX's kernel, the one training and simulation run (compiled once, cached on disk).
lumitexel_kernel = make_lumitexel_kernel(ggx_load, ggx_point, ggx_lobe, ggx_post_load, ggx_post, "ggx",
                                         cache=True)
#: GGX's kernel for points with height-correlated masking (compiled on first use, cached on disk).
lumitexel_kernel_masked = make_lumitexel_kernel(ggx_load, ggx_point, ggx_lobe, ggx_post_load, ggx_post_masked,
                                                "ggx_masked", cache=True)


@nb.njit(fastmath=_FASTMATH, cache=True)
def hide_cap_kernel(x, a, c, rows, lx, ly, lz, out):
    """Zero ``out[rows[p], l]`` where the unit direction ``d`` from world point ``x[p]`` to LED ``l``
    has ``d . a[p] > c[p]`` (``a`` a world-frame unit axis). Float32; ``out (R, L)`` in place."""
    zero = np.float32(0.0)
    for p in range(x.shape[0]):
        px, py, pz = x[p, 0], x[p, 1], x[p, 2]
        ax, ay, az, cp = a[p, 0], a[p, 1], a[p, 2], c[p]
        row = out[rows[p]]
        for l in range(lx.shape[0]):
            dx, dy, dz = lx[l] - px, ly[l] - py, lz[l] - pz
            if dx * ax + dy * ay + dz * az > cp * math.sqrt(dx * dx + dy * dy + dz * dz):
                row[l] = zero
