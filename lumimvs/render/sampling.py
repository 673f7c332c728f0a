"""Random training samples: lumitexel pairs of one surface point seen at two turntable angles.

The generator of DESIGN.md ("Samples"): position uniform in the rig's working volume, normal
uniform on the sphere, tangent angle U[0, pi) around the normal, alpha_x and alpha_y log-uniform
in [0.006, 0.5] with pairs where both exceed 0.35 rejected, rho_d U[0, 1], rho_s U[0, 10], and two
turntable angles at which the point faces the camera (n . w_o > 0). Everything is drawn from one
``numpy.random.Generator``, so a seed gives the same batch on every machine.

Optionally (``SamplingConfig.occlusion``) a share of the points is self-shadowed: a random occluder
fixed in the object frame hides the LEDs in a spherical cap of directions in both views of the
pair, as the rim of a bowl or a neighbouring part of an object does. The turntable turns the
occluder with the object, so each view loses a different set of LEDs. The paper's generator has
no occlusion. Fine-tuning the shipped model with it did not help the built-in concave bowl
(``docs/results.md``, "Fine-tuning with self-shadowing"); it is there for longer trainings.

Optionally (``SamplingConfig.metal_share``) a share of the points gets a brushed-metal material
(dark, shiny, strongly anisotropic), which the paper's generator draws for ~3 % of the points.
The shipped model's last 84 K steps used a share of 0.25 (``docs/results.md``, "Fine-tuning
with brushed metals").

Optionally (``SamplingConfig.max_pair_angle``) the two views of a pair are at most that many
degrees of turntable apart, the baselines the stereo matches over; the paper's generator draws any
two angles. Optionally (``SamplingConfig.cluster_size``) the batch is clusters of neighbouring
points, so that the loss's negatives include points a few mm away. Neither helped in a fine-tune
(``docs/results.md``, "Training for what the stereo uses").

Optionally (``SamplingConfig.conductor_share``, ``exact_dielectric_share``) points get another
Fresnel than Schlick's at F0 = 0.04 (``lumimvs.render.fresnel``): conductors of real metals' complex
indices, little diffuse and a metal's specular scale, and dielectrics with the exact Fresnel of an
IOR range (``docs/results.md``, "Conductors and Fresnel in the generator").
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from lumimvs.render.brdf import DEFAULT_BRDF, get_brdf
from lumimvs.render.fresnel import Fresnel
from lumimvs.render.kernels import hide_cap_kernel
from lumimvs.render.lumitexel import render_lumitexels, rig_cache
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
    occlusion: float = 0.0
    """Share of the points given a random occluder (0 = none, the paper's generator): the LEDs whose
    object-frame direction ``d`` from the point lies in the cap ``d . a > c`` (``a`` uniform on the
    sphere, ``c`` uniform in ``occluder_offset_range``) are dark in both lumitexels of the pair.
    Caps that would hide the camera in either view are redrawn."""
    occluder_offset_range: tuple[float, float] = (-0.8, 0.8)
    """Range of the cap offset ``c``: -0.8 leaves only a narrow cone of sky (the bottom of a deep
    bowl), 0.8 hides a small cap (a nearby bump)."""
    metal_share: float = 0.0
    """Share of the points redrawn from a brushed-metal prior (0 = none, the paper's generator):
    ``metal_rho_d_range``, ``metal_rho_s_range``, ``alpha_x`` log-uniform in ``metal_alpha_x_range``
    (across the brushing) and ``alpha_y`` in ``metal_alpha_y_range`` (along it). In the paper's
    generator such materials (dark, shiny, strongly anisotropic) are ~3 % of the points."""
    metal_rho_d_range: tuple[float, float] = (0.0, 0.1)
    """Diffuse albedo of the brushed-metal points (uniform)."""
    metal_rho_s_range: tuple[float, float] = (1.0, 10.0)
    """Specular albedo of the brushed-metal points (uniform)."""
    metal_alpha_x_range: tuple[float, float] = (0.006, 0.05)
    """Sharp GGX roughness of the brushed-metal points (log-uniform)."""
    metal_alpha_y_range: tuple[float, float] = (0.1, 0.5)
    """Blurred GGX roughness of the brushed-metal points (log-uniform)."""
    max_pair_angle: float | None = None
    """Largest turntable angle (degrees) between the two views of a pair (``None``: any two angles
    at which the point faces the camera, the paper's generator). The stereo only matches a view
    with its nearest sources (6 sources of 24 views: within 45 deg), so pairs further apart ask
    the network for an invariance that is never used. The first angle is drawn as before, the
    second uniformly within this many degrees of it."""
    cluster_size: int = 1
    """Points per cluster (1 = independent points, the paper's generator). With ``c > 1`` the batch
    is ``ceil(k / c)`` random anchors, each with ``c - 1`` neighbours on a sphere patch through it
    (see ``neighbours``), of the same material and seen at the same two turntable angles: the
    negatives of ``L_main`` then include points a few mm away, the discrimination that stereo
    precision needs, which random negatives across the working volume rarely ask for."""
    cluster_radius: float = 3.0
    """Largest geodesic distance (mm) of a neighbour from its anchor (uniform in the disc)."""
    cluster_max_curvature: float = 0.1
    """Largest absolute curvature (1/mm) of the sphere patch of a cluster: the signed curvature is
    uniform in ``[-this, this]`` (convex and concave; 0.1 = a 10 mm radius)."""
    noise_sigma: float = 0.0
    """Multiplicative noise N(1, sigma) on every lumitexel entry (0 = none). The network's own
    measurement noise is applied by its pattern layer; this one is for robustness studies."""
    led_gain_sigma: float = 0.0
    """Calibration error of the LED intensities (0 = none): every LED's entries are multiplied by
    ``max(0, N(1, sigma))``, one factor per LED shared by the whole batch (one rig, mis-calibrated)."""
    led_position_sigma: float = 0.0
    """Calibration error of the LED positions, mm (0 = none): every LED sits ``N(0, sigma^2)`` per
    axis off where the rig says, one offset per LED shared by the whole batch, and the lumitexels
    are rendered with the moved LEDs (the network still reads the rig as calibrated)."""
    led_size: float = 0.0
    """Side of each LED's square emitting area, mm (0 = point LEDs, the paper's generator): the
    lumitexel is the mean over ``led_size_samples`` point LEDs spread over the square (stratified,
    redrawn per batch), each with the LED's normal, profile and a share of its intensity."""
    led_size_samples: int = 4
    """Point LEDs per square emitter (a square number); the rendering costs that many times more."""
    view_gain_sigma: float = 0.0
    """Camera gain error per view (0 = none): each lumitexel (a point at one view) is multiplied by
    ``max(0, N(1, sigma))``; the two views of a pair get independent factors."""
    interreflection: float = 0.0
    """Share of the points lit also by a smooth interreflection (0 = none, the paper's generator):
    an additive term ``s * mean(c) * 4 max(0, d_l . a)`` on lumitexel ``c``, low-frequency in LED
    space, with ``d_l`` the world direction from the working volume's centre to LED ``l``, ``a`` a
    random unit axis fixed in the object frame (the neighbouring surface that bounces the light,
    turned with the object) and ``s`` uniform in ``[0, interreflection_strength]``; the lobe
    averages to about ``s * mean(c)`` over the sphere."""
    interreflection_strength: float = 0.3
    """Largest strength ``s`` of the interreflection term, relative to the lumitexel's mean."""
    conductor_share: float = 0.0
    """Share of the points redrawn as conductors (0 = none, the paper's generator): one (metal, colour
    channel) of ``lumimvs.render.fresnel.METALS`` uniformly, a grey complex IOR, with the Fresnel of
    ``conductor_fresnel``, ``rho_d`` in ``conductor_rho_d_range``, ``rho_s`` in
    ``conductor_rho_s_range`` and the roughness drawn as for every point (or log-uniformly in
    ``conductor_alpha_range``). The paper's generator has Schlick at F0 = 0.04 only, whose
    normal-incidence reflectance is a tenth of a metal's."""
    conductor_fresnel: Literal["exact", "schlick"] = "exact"
    """``exact``: the conductor's exact Fresnel of its complex IOR; ``schlick``: Schlick's with that
    IOR's normal-incidence reflectance as F0 (the usual approximation of a metal)."""
    conductor_rho_d_range: tuple[float, float] = (0.0, 0.05)
    """Diffuse albedo of the conductors (uniform): little, a metal has none."""
    conductor_rho_s_range: tuple[float, float] = (0.25, 1.0)
    """Specular scale of the conductors (uniform); 1 is a clean polished metal, its Fresnel then
    gives the reflectance (0.5-0.98 at normal incidence for the table's metals)."""
    conductor_alpha_range: tuple[float, float] | None = None
    """GGX roughness of the conductors, alpha_x and alpha_y log-uniform and independent; ``None``
    keeps the roughness drawn for every point."""
    exact_dielectric_share: float = 0.0
    """Share of the points that are not conductors whose Fresnel is a dielectric's exact one, of an
    IOR uniform in ``dielectric_ior_range`` (0 = Schlick at F0 = 0.04, the paper's: the exact
    Fresnel of IOR 1.5 has that F0 but rises later and more steeply towards grazing)."""
    dielectric_ior_range: tuple[float, float] = (1.3, 1.8)
    """IOR range of the exact dielectrics (F0 0.017-0.082)."""
    coat_share: float = 0.0
    """Share of the points that are not conductors drawn as plastics (0 = none, the paper's
    generator): a rough dielectric coat, of the point's roughness and an IOR uniform in
    ``dielectric_ior_range``, over its diffuse base, whose light then passes the coat in and out
    (``lumimvs.render.coat``); the specular term takes the coat's exact Fresnel. Mitsuba's
    ``roughplastic`` is this material."""
    coat_brushed_metals: bool = False
    """Whether the coats fall on the brushed-metal points (``metal_share``) too, as in the first
    plastics runs (`docs/results.md`, "Plastics in the generator"); by default they do not: a
    coat over a diffuse base is no model of a brushed metal."""
    correlated_masking_share: float = 0.0
    """Share of the points with height-correlated Smith masking-shadowing ``1 / (1 + Lambda_i +
    Lambda_o)`` instead of the separable ``G1(w_i) G1(w_o)`` (0 = none, the paper's generator)."""


@dataclass
class TrainingBatch:
    """``k`` points, each rendered at two turntable angles.

    Attributes:
        lumitexels: ``(k, 2, L)`` float32, grey lumitexels at angle 0 and angle 1 of each point.
        theta: ``(k, 2)`` float64 turntable angles, radians.
        view_spec: ``(k, 2, 2)`` float32 ``[cos theta, sin theta]`` (the network's view input).
        points: the object-frame points and materials.
        occluder_axis, occluder_offset: ``(k, 3)`` and ``(k,)``, the cap ``d . axis > offset`` of
            object-frame LED directions hidden at each point (offset 2: none); ``None`` when the
            sampling has no occlusion.
        bounce_axis, bounce_strength: ``(k, 3)`` object-frame axes and ``(k,)`` strengths of the
            interreflection terms (strength 0: none); ``None`` without ``interreflection``.
        led_gain: ``(L,)`` LED calibration factors; ``None`` without ``led_gain_sigma``.
        led_offset: ``(L, 3)`` world offsets (mm) of the LEDs that lit the batch; ``None`` without
            ``led_position_sigma``.
        view_gain: ``(k, 2)`` camera gain factors; ``None`` without ``view_gain_sigma``.
        fresnel: the points' ``Fresnel``; ``None`` (Schlick at 0.04) without the Fresnel options.
    """

    lumitexels: np.ndarray
    theta: np.ndarray
    view_spec: np.ndarray
    points: SurfacePoints
    occluder_axis: np.ndarray | None = None
    occluder_offset: np.ndarray | None = None
    bounce_axis: np.ndarray | None = None
    bounce_strength: np.ndarray | None = None
    led_gain: np.ndarray | None = None
    led_offset: np.ndarray | None = None
    view_gain: np.ndarray | None = None
    fresnel: Fresnel | None = None


def _orthonormal_tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to unit ``n (k, 3)`` and to each other (Duff et al. 2017)."""
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t1 = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], -1)
    t2 = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], -1)
    return t1, t2


def sample_points(rng: np.random.Generator, k: int, rig: Rig, cfg: SamplingConfig = SamplingConfig(),
                  brdf: str = DEFAULT_BRDF) -> SurfacePoints:
    """``k`` random object-frame surface points with random materials of ``brdf`` (without a
    Fresnel; ``sample_points_with_fresnel`` for GGX's Fresnel options)."""
    pts, fresnel = sample_points_with_fresnel(rng, k, rig, cfg, brdf)
    if fresnel is not None:
        raise ValueError("the sampling has Fresnel options: use sample_points_with_fresnel")
    return pts


def sample_points_with_fresnel(rng: np.random.Generator, k: int, rig: Rig, cfg: SamplingConfig = SamplingConfig(),
                               brdf: str = DEFAULT_BRDF) -> tuple[SurfacePoints, Fresnel | None]:
    """``k`` random points as ``sample_points`` draws them, and their ``Fresnel`` (``None`` without
    ``conductor_share`` or ``exact_dielectric_share``: Schlick at 0.04). The materials are the
    BRDF's ``sample_material``, drawn after the positions and frames."""
    lo, hi = (np.asarray(cfg.working_volume) if cfg.working_volume is not None else rig.working_volume)
    pos = rng.uniform(lo, hi, size=(k, 3))
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t1, t2 = _orthonormal_tangents(n)
    phi = rng.uniform(0.0, np.pi, size=k)
    tangent = np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2
    material, fresnel = get_brdf(brdf).sample_material(rng, k, cfg)
    return SurfacePoints(position=pos, normal=n, tangent=tangent, **material), fresnel


def led_directions_object_frame(points: SurfacePoints, theta: np.ndarray, rig: Rig) -> np.ndarray:
    """``(P, L, 3)`` unit directions from each point to every LED, in the object frame, with the
    object turned by ``theta (P,)``. The slow, obvious definition (tests compare ``occluder_visibility`` with it)."""
    R = rotation_z(np.asarray(theta, dtype=np.float64))              # (P, 3, 3) object -> world
    world = np.einsum("pij,pj->pi", R, points.position)
    d = rig.leds.positions[None] - world[:, None]                      # (P, L, 3) world
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return np.einsum("pji,plj->pli", R, d)                             # R^T d


def occluder_visibility(points: SurfacePoints, theta: np.ndarray, rig: Rig, axis: np.ndarray,
                        offset: np.ndarray) -> np.ndarray:
    """``(P, L)`` float32: 0 where the LED's object-frame direction ``d`` from the point satisfies
    ``d . axis > offset``, else 1. ``axis (P, 3)`` unit, object frame; ``offset (P,)``; the object is
    turned by ``theta (P,)``. ``led_directions_object_frame`` is the slow definition it is tested against."""
    out = np.ones((len(points), rig.n_leds), np.float32)
    _hide_cap(out, np.arange(len(points)), points.position, np.asarray(theta, dtype=np.float64), axis, offset, rig)
    return out


def _hide_cap(out, rows, position, theta, axis, offset, rig) -> None:
    """Zero the LEDs of ``out[rows[p]]`` hidden by cap ``p``: computed in the world frame
    (``d_w . (R a) > c``) by a numba kernel, in place."""
    R = rotation_z(theta)
    x = np.einsum("pij,pj->pi", R, position).astype(np.float32)
    a = np.einsum("pij,pj->pi", R, axis).astype(np.float32)
    soa, *_ = rig_cache.get(rig)
    hide_cap_kernel(x, a, np.ascontiguousarray(offset, np.float32), np.ascontiguousarray(rows, np.int64),
                    soa["px"], soa["py"], soa["pz"], out)


def random_occluders(rng: np.random.Generator, camera_dirs: np.ndarray, share: float,
                     offset_range: tuple[float, float] = (-0.8, 0.8), tries: int = 16):
    """Random caps ``d . axis > offset`` for a ``share`` of ``P`` points, none hiding the camera.

    Args:
        camera_dirs: ``(P, V, 3)`` unit object-frame directions from each point to the camera in
            each of its views.

    Returns:
        ``axis (P, 3)``, ``offset (P,)`` and ``occluded (P,)`` bool. A point whose caps all hid
        the camera after ``tries`` draws is left unoccluded.
    """
    P = len(camera_dirs)
    occluded = rng.random(P) < share
    axis = np.zeros((P, 3))
    offset = np.full(P, 2.0)  # > 1: hides nothing
    todo = np.flatnonzero(occluded)
    for _ in range(tries):
        if not len(todo):
            break
        a = rng.normal(size=(len(todo), 3))
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        c = rng.uniform(*offset_range, size=len(todo))
        ok = np.all(np.einsum("pvi,pi->pv", camera_dirs[todo], a) <= c[:, None], axis=1)
        axis[todo[ok]], offset[todo[ok]] = a[ok], c[ok]
        todo = todo[~ok]
    occluded[todo] = False
    return axis, offset, occluded


def facing_camera(points: SurfacePoints, theta: np.ndarray, camera_center: np.ndarray) -> np.ndarray:
    """``(k, m)`` bool: does point i face the camera (n . w_o > 0) when turned by ``theta[i, j]``?"""
    R = rotation_z(theta)                                   # (k, m, 3, 3)
    x = np.einsum("kmij,kj->kmi", R, points.position)
    n = np.einsum("kmij,kj->kmi", R, points.normal)
    return np.einsum("kmi,kmi->km", n, camera_center - x) > 0


def sample_training_batch(rig: Rig, k: int, rng: np.random.Generator, cfg: SamplingConfig = SamplingConfig(),
                          out: np.ndarray | None = None, brdf: str = DEFAULT_BRDF) -> TrainingBatch:
    """Draw ``k`` points of ``brdf`` materials and two visible turntable angles each, and render both lumitexels.

    ``out`` may be a preallocated ``(2k, 1, L)`` float32 buffer for the renderer.
    """
    cam = rig.camera.center
    chosen_pts: list[SurfacePoints] = []
    chosen_theta: list[np.ndarray] = []
    chosen_fresnel: list[Fresnel] = []
    need = k
    if cfg.cluster_size > 1:
        need = -(-k // cfg.cluster_size)  # the anchors
    while need > 0:
        pts, fres = sample_points_with_fresnel(rng, need, rig, cfg, brdf)
        cand = rng.uniform(0.0, 2 * np.pi, size=(need, cfg.angle_candidates))
        vis = facing_camera(pts, cand, cam)
        # random order of the candidates, visible ones first: the first two are a random visible pair
        order = np.argsort(~vis + rng.uniform(0, 0.5, size=vis.shape), axis=1)
        if cfg.max_pair_angle is None:
            ok = vis.sum(axis=1) >= 2
            pair = np.take_along_axis(cand, order[:, :2], axis=1)
        else:  # the second angle within max_pair_angle of the first visible one
            first = np.take_along_axis(cand, order[:, :1], axis=1)[:, 0]
            gap = np.deg2rad(cfg.max_pair_angle)
            cand2 = first[:, None] + rng.uniform(-gap, gap, size=cand.shape)
            vis2 = facing_camera(pts, cand2, cam)
            ok = vis.any(axis=1) & vis2.any(axis=1)
            pair = np.stack([first, cand2[np.arange(need), np.argmax(vis2, axis=1)]], axis=1)
        idx = np.flatnonzero(ok)
        chosen_pts.append(pts.take(idx))
        chosen_theta.append(pair[idx])
        if fres is not None:
            chosen_fresnel.append(fres.take(idx))
        need -= len(idx)
    points = _concat(chosen_pts)
    theta = np.concatenate(chosen_theta)
    fresnel = Fresnel.concat(chosen_fresnel) if chosen_fresnel else None
    if cfg.cluster_size > 1:
        points, theta, anchor = _clusters(points, theta, k, rng, cfg, cam)
        fresnel = None if fresnel is None else fresnel.take(anchor)
    extra = {}
    if cfg.led_position_sigma > 0:  # drawn only when on, so the default keeps its stream
        extra["led_offset"] = rng.normal(0.0, cfg.led_position_sigma, size=(rig.n_leds, 3))
        rig = moved_leds(rig, extra["led_offset"])
    both = _concat([points, points])
    both_theta = np.concatenate([theta[:, 0], theta[:, 1]])
    both_fresnel = None if fresnel is None else Fresnel.concat([fresnel, fresnel])
    rigs = [rig]
    if cfg.led_size > 0:  # a square emitter: the mean of point LEDs spread over it
        rigs = [moved_leds(rig, o) for o in led_area_offsets(rig, cfg.led_size, cfg.led_size_samples, rng)]
    lum = render_lumitexels(both, rigs[0], both_theta, out=out, fresnel=both_fresnel, brdf=brdf)
    for r in rigs[1:]:
        lum += render_lumitexels(both, r, both_theta, fresnel=both_fresnel, brdf=brdf)
    if len(rigs) > 1:
        lum *= np.float32(1.0 / len(rigs))
    if lum.ndim == 3:
        lum = lum[:, 0]
    lum = np.stack([lum[:k], lum[k:]], axis=1)
    occluder = (None, None)
    if cfg.occlusion > 0:
        occluder = _occlude(lum, points, theta, rig, rng, cfg)
    # each drawn only when its option is on, after everything else, so the other streams stay as they were
    if cfg.interreflection > 0:
        axis = rng.normal(size=(k, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        strength = rng.uniform(0.0, cfg.interreflection_strength, size=k) * (rng.random(k) < cfg.interreflection)
        lum += interreflection_term(lum, theta, rig, axis, strength)
        extra.update(bounce_axis=axis, bounce_strength=strength)
    if cfg.led_gain_sigma > 0:
        gain = np.maximum(rng.normal(1.0, cfg.led_gain_sigma, size=lum.shape[-1]), 0.0)
        lum *= gain.astype(np.float32)
        extra["led_gain"] = gain
    if cfg.view_gain_sigma > 0:
        gain = np.maximum(rng.normal(1.0, cfg.view_gain_sigma, size=(k, 2)), 0.0)
        lum *= gain[..., None].astype(np.float32)
        extra["view_gain"] = gain
    if cfg.noise_sigma > 0:
        lum = lum * rng.normal(1.0, cfg.noise_sigma, size=lum.shape).astype(np.float32)
    view_spec = np.stack([np.cos(theta), np.sin(theta)], -1).astype(np.float32)
    return TrainingBatch(lum, theta, view_spec, points, *occluder, **extra, fresnel=fresnel)


def led_area_offsets(rig: Rig, size: float, samples: int, rng: np.random.Generator) -> np.ndarray:
    """``(samples, L, 3)`` offsets (mm, world) that spread every LED over the square of side ``size``
    in its emitting plane, stratified: one uniform point in each cell of a ``n x n`` grid,
    ``samples = n^2`` (the square's sides along tangents of the LED normal)."""
    n = int(round(np.sqrt(samples)))
    if n < 1 or n * n != samples:
        raise ValueError(f"led_size_samples must be a square number (1, 4, 9, ...), got {samples}")
    t1, t2 = _orthonormal_tangents(rig.leds.normals)
    cell = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 1, 2)
    uv = ((cell + rng.random((samples, rig.n_leds, 2))) / n - 0.5) * size   # (samples, L, 2)
    return uv[..., :1] * t1 + uv[..., 1:] * t2


def moved_leds(rig: Rig, offset: np.ndarray) -> Rig:
    """A copy of ``rig`` whose LEDs sit at ``positions + offset (L, 3)`` (mm, world frame)."""
    return replace(rig, leds=replace(rig.leds, positions=rig.leds.positions + offset))


def interreflection_term(lum: np.ndarray, theta: np.ndarray, rig: Rig, axis: np.ndarray,
                         strength: np.ndarray) -> np.ndarray:
    """``(k, 2, L)`` float32 smooth interreflection ``s * mean(c) * 4 max(0, d_l . R(theta) a)`` of
    ``SamplingConfig.interreflection`` for lumitexels ``lum (k, 2, L)`` at angles ``theta (k, 2)``,
    object-frame axes ``axis (k, 3)`` and strengths ``strength (k,)``."""
    centre = np.mean(np.asarray(rig.working_volume, dtype=np.float64), axis=0)
    d = rig.leds.positions - centre
    d /= np.linalg.norm(d, axis=1, keepdims=True)                      # (L, 3) world
    a = np.einsum("kvij,kj->kvi", rotation_z(theta), axis)              # (k, 2, 3) world
    lobe = 4.0 * np.maximum(np.einsum("kvi,li->kvl", a, d), 0.0)
    level = strength[:, None, None] * lum.mean(axis=-1, keepdims=True, dtype=np.float64)
    return (level * lobe).astype(np.float32)


def _occlude(lum, points, theta, rig, rng, cfg):
    """Apply a random occluder to both views of a ``cfg.occlusion`` share of the points of ``lum (k, 2, L)``,
    in place; returns the caps' ``axis (k, 3)`` and ``offset (k,)``."""
    R = rotation_z(theta)                                               # (k, 2, 3, 3)
    world = np.einsum("kvij,kj->kvi", R, points.position)
    to_cam = rig.camera.center - world
    to_cam /= np.linalg.norm(to_cam, axis=-1, keepdims=True)
    cam_obj = np.einsum("kvji,kvj->kvi", R, to_cam)                     # R^T: object frame
    axis, offset, occluded = random_occluders(rng, cam_obj, cfg.occlusion, cfg.occluder_offset_range)
    idx = np.repeat(np.flatnonzero(occluded), 2)                        # both views of each occluded point
    views = np.tile([0, 1], len(idx) // 2)
    _hide_cap(lum.reshape(-1, lum.shape[-1]), 2 * idx + views, points.position[idx], theta[idx, views],
              axis[idx], offset[idx], rig)
    return axis, offset


def neighbours(anchor: SurfacePoints, offset: np.ndarray, curvature: np.ndarray) -> SurfacePoints:
    """Points on spheres through the anchors: ``offset (P, 2)`` geodesic displacement (mm) in each
    anchor's (tangent, bitangent) frame, ``curvature (P,)`` signed (1/mm; > 0 convex, the sphere's
    centre behind the surface; 0 a plane). Same material; the tangent is the anchor's, made
    orthogonal to the new normal."""
    n, t, b = anchor.normal, anchor.tangent, anchor.bitangent
    s = np.linalg.norm(offset, axis=1)
    u = (offset[:, :1] * t + offset[:, 1:] * b) / np.maximum(s, 1e-12)[:, None]
    phi = s * curvature
    flat = np.abs(curvature) < 1e-9
    k_safe = np.where(flat, 1.0, curvature)
    along = np.where(flat, s, np.sin(phi) / k_safe)          # sin(s k) / k -> s
    up = np.where(flat, 0.0, (np.cos(phi) - 1.0) / k_safe)    # (cos(s k) - 1) / k -> 0
    position = anchor.position + along[:, None] * u + up[:, None] * n
    normal = np.cos(phi)[:, None] * n + np.sin(phi)[:, None] * u
    tangent = t - np.sum(t * normal, axis=1, keepdims=True) * normal
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return SurfacePoints(position=position, normal=normal, tangent=tangent, rho_d=anchor.rho_d.copy(),
                         rho_s=anchor.rho_s.copy(), alpha_x=anchor.alpha_x.copy(), alpha_y=anchor.alpha_y.copy())


def _clusters(anchors: SurfacePoints, theta: np.ndarray, k: int, rng: np.random.Generator, cfg: SamplingConfig,
              cam: np.ndarray, tries: int = 8):
    """``k`` points: each anchor followed by its ``cluster_size - 1`` neighbours, all at the
    anchor's angles; also each point's anchor index. A neighbour that does not face the camera at both angles is redrawn; after
    ``tries`` it goes flat (curvature 0: the anchor's normal, which faces the camera wherever the
    point moves in the tangent plane)."""
    c = cfg.cluster_size
    a = np.repeat(np.arange(len(anchors)), c)[:k]
    mates = np.flatnonzero(np.arange(len(a)) % c != 0)
    base = anchors.take(a[mates])
    r = cfg.cluster_radius * np.sqrt(rng.random(len(mates)))
    ang = rng.uniform(0, 2 * np.pi, len(mates))
    offset = np.stack([r * np.cos(ang), r * np.sin(ang)], 1)
    curv = rng.uniform(-cfg.cluster_max_curvature, cfg.cluster_max_curvature, len(mates))
    views = theta[a[mates]]
    for _ in range(tries):
        bad = ~facing_camera(neighbours(base, offset, curv), views, cam).all(axis=1)
        if not bad.any():
            break
        curv[bad] = rng.uniform(-cfg.cluster_max_curvature, cfg.cluster_max_curvature, int(bad.sum()))
    else:
        curv[~facing_camera(neighbours(base, offset, curv), views, cam).all(axis=1)] = 0.0
    pts = neighbours(base, offset, curv)
    out = anchors.take(a)
    for f in _FIELDS:
        getattr(out, f)[mates] = getattr(pts, f)
    return out, theta[a], a


_FIELDS = ("position", "normal", "tangent", "rho_d", "rho_s", "alpha_x", "alpha_y")


def _concat(parts: list[SurfacePoints]) -> SurfacePoints:
    return SurfacePoints(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))
