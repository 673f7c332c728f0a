"""The slow, obvious lumitexel renderer (float64): the definition the fast paths are tested against.

Eq. 1-3 of the paper with each LED a point light (DESIGN.md, "Physics"):

    c(l; p) = E_l * Psi(max(0, -w_i . n_l)) * f(w_i', w_o') * max(0, n . w_i) / r^2
"""

from __future__ import annotations

import numpy as np

from lumimvs.render.brdf import DEFAULT_BRDF, get_brdf
from lumimvs.render.points import SurfacePoints
from lumimvs.rig.rig import Rig


def render_lumitexels_reference(points: SurfacePoints, rig: Rig, theta, visibility=None, fresnel=None,
                                brdf: str = DEFAULT_BRDF) -> np.ndarray:
    """Lumitexels ``(P, C, L)`` float64 of object-frame ``points`` at turntable angle(s) ``theta``.

    ``theta`` is a scalar or ``(P,)``; ``visibility`` an optional ``(P, L)`` factor in [0, 1];
    ``fresnel`` an optional per-point ``lumimvs.render.fresnel.Fresnel`` (default Schlick at 0.04);
    ``brdf`` a registered name (``lumimvs.render.brdf``).
    """
    model = get_brdf(brdf)
    params = model.point_params(points, fresnel)
    world = points.rotated(theta)
    camera_center = rig.camera.center
    led_pos, led_nrm, led_e = rig.leds.positions, rig.leds.normals, rig.leds.intensities
    rho_d = points.rho_d_channels.astype(np.float64)
    out = np.zeros((len(points), rho_d.shape[1], rig.n_leds))
    for p in range(len(points)):
        x, n, t = world.position[p], world.normal[p], world.tangent[p]
        frame = np.stack([t, np.cross(n, t), n])  # rows: local x, y, z in world coordinates

        to_led = led_pos - x
        r2 = np.sum(to_led**2, axis=1)
        wi = to_led / np.sqrt(r2)[:, None]
        wo = camera_center - x
        wo = wo / np.linalg.norm(wo)

        emission = rig.leds.profile(np.maximum(0.0, -np.sum(wi * led_nrm, axis=1)))
        wi_local, wo_local = wi @ frame.T, np.broadcast_to(frame @ wo, wi.shape)
        cos_i = np.maximum(0.0, wi_local[:, 2])
        own = {name: v[p] for name, v in params.items()}
        for c in range(rho_d.shape[1]):
            with np.errstate(divide="ignore", invalid="ignore"):
                f = model.eval(wi_local, wo_local, {"rho_d": rho_d[p, c], **own})
            out[p, c] = led_e * emission * f * cos_i / r2
        if visibility is not None:
            out[p] *= visibility[p]
    return out
