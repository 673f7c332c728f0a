"""Fused float32 CPU kernels for lumitexels (numba), the fast path of the renderer.

The inner loop over LEDs is branch-free and reads the LEDs as per-axis arrays (structure of
arrays), so LLVM vectorises it; the loop over points runs in parallel threads. The algebra is that
of ``lumimvs.render.ggx`` with the ``cos_i`` of the rendering equation cancelled against the
``1 / (4 cos_i cos_o)`` of the specular term:

    c = E Psi / r^2 * (rho_d / pi * cos_i + rho_s D F G1(w_i) G1(w_o) / (4 cos_o))
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from lumimvs.render.ggx import F0_DIELECTRIC

PSI_COSINE, PSI_POWER, PSI_TABLE = 0, 1, 2
_FASTMATH = {"contract", "arcp", "reassoc", "nsz"}  # no nnan/ninf/afn: inputs are guarded, and approximate functions buy nothing here
_INV_PI = 1.0 / math.pi


def _make_kernel(psi_mode: int):
    """Compile one kernel per emission profile so no profile branch sits in the hot loop."""

    @nb.njit(inline="always", fastmath=_FASTMATH)
    def psi(cos_l, exponent, table):
        c = max(cos_l, np.float32(0.0))
        if psi_mode == PSI_COSINE:
            return c
        elif psi_mode == PSI_POWER:
            return math.exp(exponent * math.log(max(c, np.float32(1e-30))))
        else:
            x = c * np.float32(len(table) - 1)
            i = min(int(x), len(table) - 2)
            fr = x - np.float32(i)
            return table[i] * (np.float32(1.0) - fr) + table[i + 1] * fr

    @nb.njit(parallel=True, fastmath=_FASTMATH, cache=True)
    def kernel(pos, nrm, tan, rho_d, rho_s, ax_, ay_, cam, lx, ly, lz, lnx, lny, lnz, le, exponent, table, out):
        n_pts, n_ch, n_led = out.shape
        one, zero, f0 = np.float32(1.0), np.float32(0.0), np.float32(F0_DIELECTRIC)
        for p in nb.prange(n_pts):
            px, py, pz = pos[p, 0], pos[p, 1], pos[p, 2]
            nx, ny, nz = nrm[p, 0], nrm[p, 1], nrm[p, 2]
            tx, ty, tz = tan[p, 0], tan[p, 1], tan[p, 2]
            bx, by, bz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
            ax, ay = ax_[p], ay_[p]
            ox, oy, oz = cam[0] - px, cam[1] - py, cam[2] - pz
            inv = one / math.sqrt(ox * ox + oy * oy + oz * oz)
            ox, oy, oz = ox * inv, oy * inv, oz * inv
            # view direction in the local frame
            uo, vo, co = ox * tx + oy * ty + oz * tz, ox * bx + oy * by + oz * bz, ox * nx + oy * ny + oz * nz
            if co <= zero:
                out[p, :, :] = zero
                continue
            g1o = np.float32(2.0) * co / (co + math.sqrt(co * co + ax * ax * uo * uo + ay * ay * vo * vo))
            spec_scale = rho_s[p] * g1o / (np.float32(4.0) * co) * np.float32(_INV_PI) / (ax * ay)
            iax2, iay2 = one / (ax * ax), one / (ay * ay)
            ax2, ay2 = ax * ax, ay * ay
            kd0 = rho_d[p, 0] * np.float32(_INV_PI)
            scratch_d = np.empty(n_led if n_ch > 1 else 0, dtype=np.float32)
            scratch_s = np.empty(n_led if n_ch > 1 else 0, dtype=np.float32)
            for l in range(n_led):
                dx, dy, dz = lx[l] - px, ly[l] - py, lz[l] - pz
                r2 = dx * dx + dy * dy + dz * dz
                ir = one / math.sqrt(r2)
                wx, wy, wz = dx * ir, dy * ir, dz * ir
                e = le[l] * psi(-(wx * lnx[l] + wy * lny[l] + wz * lnz[l]), exponent, table) / r2
                ui, vi, ci = wx * tx + wy * ty + wz * tz, wx * bx + wy * by + wz * bz, wx * nx + wy * ny + wz * nz
                cos_i = max(ci, zero)
                hu, hv, hc = ui + uo, vi + vo, ci + co
                ih = one / math.sqrt(max(hu * hu + hv * hv + hc * hc, np.float32(1e-12)))
                hu, hv, hc = hu * ih, hv * ih, hc * ih
                cos_d = min(max(ui * hu + vi * hv + ci * hc, zero), one)
                q = hu * hu * iax2 + hv * hv * iay2 + hc * hc
                m = one - cos_d
                m2 = m * m
                fres = f0 + (one - f0) * (m2 * m2 * m)
                g1i = np.float32(2.0) * cos_i / (cos_i + math.sqrt(ci * ci + ax2 * ui * ui + ay2 * vi * vi))
                spec = spec_scale * fres * g1i / (q * q)
                if n_ch == 1:
                    out[p, 0, l] = e * (kd0 * cos_i + spec)
                else:
                    scratch_d[l] = e * cos_i
                    scratch_s[l] = e * spec
            if n_ch > 1:
                for c in range(n_ch):
                    kd = rho_d[p, c] * np.float32(_INV_PI)
                    for l in range(n_led):
                        out[p, c, l] = kd * scratch_d[l] + scratch_s[l]

    return kernel


_KERNELS: dict[int, object] = {}


def lumitexel_kernel(psi_mode: int):
    if psi_mode not in _KERNELS:
        _KERNELS[psi_mode] = _make_kernel(psi_mode)
    return _KERNELS[psi_mode]
