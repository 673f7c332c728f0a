"""Photos from an independent path tracer: the lightstage rendered by Mitsuba 3.

``lumimvs simulate --renderer mitsuba`` makes only the photos here; the ground truth (mask, depth,
normals, surface samples) still comes from our own ray casting, so captures from both renderers
share one ground truth. The Mitsuba scene:

* each box face is one emitting rectangle whose radiance is a nearest-filtered ``n x n`` bitmap,
  one texel per LED: an LED is a square of the rig's pitch. A Lambertian area emitter of area
  ``A`` and radiance ``L`` has the intensity ``L A cos``, so ``L = E_l * value / A`` reproduces the
  rig's point-LED model ``E_l Psi(cos) / r^2`` with the cosine profile (other profiles are refused);
* the object is a triangle mesh (vertex normals when the scene is smooth), turned by the
  turntable angle, with Mitsuba's own BSDFs (``bsdf_for_material``), or the scene's raw
  ``"mitsuba_bsdf"`` dictionary;
* the camera is a ``perspective`` sensor with the rig's intrinsics, a box pixel filter (a pixel
  integrates its area, pixel centres at integer coordinates) and a ``path`` integrator that hides
  the directly seen LEDs (the background stays black, as in our simulator), with shadows and
  interreflections up to ``max_depth``.

The sampler is ``multijitter`` (stratified). All photos of a view use one sampler seed (common random numbers): the sampled paths do not depend
on the LED values, so the photos of one view are one Monte-Carlo estimate of each pixel's
lumitexel, dotted with each pattern.
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from lumimvs.capture.rays import ViewRender, cast_centre_rays, centre_ground_truth
from lumimvs.errors import LumimvsError
from lumimvs.rig import BoxLayout, Rig, rotation_z

#: where Debian/Ubuntu put libLLVM >= 16 (the LLVM variants crash with LLVM 15)
LLVM_CANDIDATES = tuple(f"/usr/lib/{arch}/libLLVM-{v}.so" for v in (19, 18, 17, 16)
                        for arch in ("x86_64-linux-gnu", "aarch64-linux-gnu")) + \
    tuple(f"/usr/lib/llvm-{v}/lib/libLLVM.so" for v in (19, 18, 17, 16))

#: stratified samples: a third to a half of the independent sampler's noise at 16 spp (docs/results.md)
SAMPLER = "multijitter"

INSTALL_HINT = ("pip install 'lumimvs[mitsuba]' (Mitsuba 3); its CPU variants need libLLVM >= 16 "
                "(apt-get install -y libllvm19, or set DRJIT_LIBLLVM_PATH to the .so)")


def mitsuba_available() -> bool:
    """Whether ``import mitsuba`` works (the tests skip on this)."""
    _set_llvm_path()
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        return False
    return True


def _set_llvm_path() -> None:
    if "DRJIT_LIBLLVM_PATH" not in os.environ:
        for p in LLVM_CANDIDATES:
            if Path(p).exists():
                os.environ["DRJIT_LIBLLVM_PATH"] = p
                return


def default_variant() -> str:
    """``LUMIMVS_MITSUBA_VARIANT`` if set, else ``cuda_ad_rgb`` with a CUDA GPU, else ``llvm_ad_rgb``."""
    v = os.environ.get("LUMIMVS_MITSUBA_VARIANT")
    if v:
        return v
    try:
        import torch

        if torch.cuda.is_available():
            return "cuda_ad_rgb"
    except ImportError:
        pass
    return "llvm_ad_rgb"


def import_mitsuba(variant: str | None = None):
    """The ``mitsuba`` module with an RGB variant set; a ``LumimvsError`` if it cannot run here."""
    _set_llvm_path()
    try:
        import mitsuba as mi
    except ImportError as e:
        raise LumimvsError(f"--renderer mitsuba: Mitsuba 3 is not installed ({e}); {INSTALL_HINT}") from None
    variant = variant or default_variant()
    if mi.variant() == variant:
        return mi
    if variant not in mi.variants():
        raise LumimvsError(f"--renderer mitsuba: variant {variant!r} not available (have: {', '.join(mi.variants())})")
    if not variant.endswith("_rgb"):
        raise LumimvsError(f"--renderer mitsuba: variant {variant!r}: only RGB variants are supported")
    try:
        mi.set_variant(variant)
        mi.Float(0.0) + 0  # the JIT backend initialises on first use
    except (ImportError, RuntimeError) as e:
        raise LumimvsError(f"--renderer mitsuba: variant {variant!r} does not start ({e}); {INSTALL_HINT}") from None
    return mi


# ------------------------------------------------------------------ checks
def check_rig(rig: Rig) -> BoxLayout:
    """Refuse what the Mitsuba lightstage cannot represent exactly; returns the box layout."""
    layout = rig.leds.layout
    if not isinstance(layout, BoxLayout) or layout.leds_per_side < 2:
        raise LumimvsError(f"--renderer mitsuba: rig {rig.name!r}: needs a box-layout rig (leds.box) with >= 2 LEDs per side")
    pos, nor = layout.geometry()
    if not (np.allclose(pos, rig.leds.positions) and np.allclose(nor, rig.leds.normals)):
        raise LumimvsError(f"--renderer mitsuba: rig {rig.name!r}: LED positions differ from the box layout")
    prof = rig.leds.profile
    if not (prof.kind == "cosine" or (prof.kind == "cosine_power" and prof.exponent == 1.0)):
        raise LumimvsError(f"--renderer mitsuba: rig {rig.name!r}: LED profile {prof.to_dict()} not supported; "
                           "Mitsuba's area emitters are Lambertian (leds.profile type 'cosine' only)")
    cam = rig.camera
    if cam.has_distortion:
        raise LumimvsError(f"--renderer mitsuba: rig {rig.name!r}: field 'camera.dist' must be zero (the perspective "
                           f"sensor has no lens distortion), got {cam.dist.tolist()}")
    K = cam.K
    if K[0, 1] != 0 or abs(K[0, 0] - K[1, 1]) > 1e-9 * K[0, 0]:
        raise LumimvsError(f"--renderer mitsuba: rig {rig.name!r}: field 'camera.K' needs square pixels and no skew "
                           f"(fx = fy, s = 0), got fx={K[0, 0]:g}, fy={K[1, 1]:g}, s={K[0, 1]:g}; a --scale that "
                           f"keeps both image sides integer keeps the pixels square (0.125 on the paper rig)")
    return layout


def _rgb(v) -> list[float]:
    return [float(x) for x in np.broadcast_to(np.asarray(v, dtype=np.float64), (3,))]


def bsdf_for_material(desc: dict, source: str = "material") -> dict:
    """Mitsuba BSDF dictionary for one of our materials.

    ``uniform`` isotropic GGX (``f = rho_d / pi + rho_s D F G / (4 cos_i cos_o)``, Schlick F0 = 0.04):
    the even mix (``blendbsdf``, weight 0.5) of ``diffuse`` with reflectance ``2 rho_d`` and
    ``roughconductor`` (GGX, ``alpha``, ``specular_reflectance = 2 rho_s``, eta = 1.5, k = 0: the
    exact dielectric Fresnel of index 1.5 in place of Schlick's). With a ``coat_ior``, Mitsuba's
    ``roughplastic`` (GGX, linear), the same material (``tests/render/test_coat.py``). Anisotropic
    (``alpha_x != alpha_y``, needs tangents Mitsuba does not get here) and spatially varying
    materials are refused.
    """
    kind = desc.get("type")
    if kind != "uniform":
        raise LumimvsError(f"--renderer mitsuba: {source}: material type {kind!r} cannot be mapped (only 'uniform'; "
                           "or give the scene a 'mitsuba_bsdf' dictionary)")
    ax = float(desc["alpha_x"])
    ay = float(desc.get("alpha_y", ax))
    if ax != ay:
        raise LumimvsError(f"--renderer mitsuba: {source}: anisotropic roughness (alpha_x {ax:g} != alpha_y {ay:g}) "
                           "cannot be mapped (Mitsuba's frame would need the tangent field as UVs)")
    rho_d, rho_s = np.asarray(desc["rho_d"], float) * np.ones(3), float(desc["rho_s"])
    if desc.get("coat_ior") is not None:
        return {"type": "roughplastic", "distribution": "ggx", "alpha": ax, "int_ior": float(desc["coat_ior"]),
                "ext_ior": 1.0, "nonlinear": False, "diffuse_reflectance": {"type": "rgb", "value": _rgb(rho_d)},
                "specular_reflectance": {"type": "rgb", "value": _rgb(rho_s)}}
    diffuse = {"type": "diffuse", "reflectance": {"type": "rgb", "value": _rgb(2 * rho_d)}}
    spec = {"type": "roughconductor", "distribution": "ggx", "alpha": ax, "eta": 1.5, "k": 0.0,
            "specular_reflectance": {"type": "rgb", "value": _rgb(2 * rho_s)}}
    if rho_s == 0:
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": _rgb(rho_d)}}
    if not rho_d.any():
        spec["specular_reflectance"]["value"] = _rgb(rho_s)
        return spec
    return {"type": "blendbsdf", "weight": 0.5, "bsdf_0": diffuse, "bsdf_1": spec}


def scene_bsdf(desc: dict) -> dict:
    """The scene's ``mitsuba_bsdf`` if given (Mitsuba's own material), else its mapped material."""
    raw = desc.get("mitsuba_bsdf")
    if raw is not None:
        if not isinstance(raw, dict) or "type" not in raw:
            raise LumimvsError(f"scene {desc.get('name')!r}: field 'mitsuba_bsdf': expected a Mitsuba BSDF dictionary with a 'type'")
        return raw
    return bsdf_for_material(desc["material"], f"scene {desc.get('name')!r}: field 'material'")


def _clip_reflectances(bsdf: dict, prefix: str = "") -> tuple[dict, dict[str, list[float]]]:
    """Mitsuba refuses RGB reflectances above 1 when it builds a BSDF, but our ``rho_s`` is a scale
    factor that may exceed 1: build with 1 and set the value afterwards (``overrides``: parameter
    path -> RGB)."""
    out, overrides = {}, {}
    for k, v in bsdf.items():
        if isinstance(v, dict) and v.get("type") == "rgb" and max(_rgb(v["value"])) > 1:
            out[k] = {"type": "rgb", "value": [min(x, 1.0) for x in _rgb(v["value"])]}
            overrides[prefix + k] = _rgb(v["value"])
        elif isinstance(v, dict) and "type" in v:
            out[k], sub = _clip_reflectances(v, prefix + k + ".")
            overrides.update(sub)
        else:
            out[k] = v
    return out, overrides


# ------------------------------------------------------------------ camera
def sensor_dict(rig: Rig, spp: int, stride: int = 1, crop: tuple[int, int, int, int] | None = None) -> dict:
    """A ``perspective`` sensor for the rig camera (every ``stride``-th pixel, as a smaller film);
    ``crop`` = ``(x0, y0, width, height)`` renders only that window of the film."""
    mi = import_mitsuba()
    cam = rig.camera
    K = cam.K
    W, H = -(-cam.width // stride), -(-cam.height // stride)
    f, cx, cy = K[0, 0] / stride, K[0, 2] / stride, K[1, 2] / stride
    # Mitsuba's camera looks along +z with +x left, +y up; OpenCV's has x right, y down
    to_world = cam.world_from_cam @ np.diag([-1.0, -1.0, 1.0, 1.0])
    film = {"type": "hdrfilm", "width": int(W), "height": int(H), "rfilter": {"type": "box"},
            "pixel_format": "rgb", "component_format": "float32", "sample_border": False}
    if crop is not None:
        film.update(crop_offset_x=int(crop[0]), crop_offset_y=int(crop[1]), crop_width=int(crop[2]),
                    crop_height=int(crop[3]))
    return {
        "type": "perspective",
        "fov": float(np.degrees(2 * np.arctan(W / (2 * f)))), "fov_axis": "x",
        # Mitsuba's film coordinates put pixel centres at +0.5; the offsets are fractions of the film
        "principal_point_offset_x": float(0.5 - (cx + 0.5) / W),
        "principal_point_offset_y": float(0.5 - (cy + 0.5) / H),
        "near_clip": 1.0, "far_clip": 1e5,
        "to_world": mi.ScalarTransform4f(to_world.tolist()),
        "sampler": {"type": SAMPLER, "sample_count": int(spp)},
        "film": film,
    }


# ------------------------------------------------------------------- scene
def _face_frames(rig: Rig, layout: BoxLayout):
    """Per face: LED indices, centre, column direction u, row direction v, emission normal."""
    n = layout.leds_per_side
    face = layout.face_index()
    out = []
    for f in range(6):
        idx = np.flatnonzero(face == f)
        p = rig.leds.positions[idx]
        u = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
        v = (p[n] - p[0]) / np.linalg.norm(p[n] - p[0])
        out.append((idx, p.mean(axis=0), u, v, rig.leds.normals[idx[0]]))
    return out


class MitsubaLightstage:
    """The Mitsuba scene of one rig and object; photos under any LED values at any turntable angle."""

    def __init__(self, scene, rig: Rig, max_depth: int = 8, bsdf: dict | None = None):
        self.mi = mi = import_mitsuba()
        self.layout = check_rig(rig)
        self.rig, self.lumimvs_scene = rig, scene
        n = self.layout.leds_per_side
        self.pitch = float(self.layout.pitch)
        self.faces = _face_frames(rig, self.layout)
        black = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}})
        items: dict[str, Any] = {"type": "scene",
                                 "integrator": {"type": "path", "max_depth": int(max_depth), "hide_emitters": True}}
        half = n * self.pitch / 2
        for f, (_idx, c, u, v, nrm) in enumerate(self.faces):
            corners = np.array([c + half * (su * u + sv * v) for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
            uv = np.array([[0.0, 0], [1, 0], [1, 1], [0, 1]])
            tris = np.array([[0, 1, 2], [0, 2, 3]])
            if np.dot(np.cross(u, v), nrm) < 0:  # the emitting side is the geometric normal's
                tris = tris[:, ::-1]
            props = mi.Properties()
            props["bsdf"] = black
            props["emitter"] = mi.load_dict({"type": "area", "radiance": {
                "type": "bitmap", "bitmap": mi.Bitmap(np.zeros((n, n, 3), np.float32)), "filter_type": "nearest",
                "raw": True, "wrap_mode": "clamp"}})
            mesh = mi.Mesh(f"led{f}", 4, 2, props=props, has_vertex_texcoords=True)
            p = mi.traverse(mesh)
            p["vertex_positions"] = mi.Float(corners.astype(np.float32).ravel())
            p["vertex_texcoords"] = mi.Float(uv.astype(np.float32).ravel())
            p["faces"] = mi.UInt32(tris.astype(np.uint32).ravel())
            p.update()
            items[f"led{f}"] = mesh
        props = mi.Properties()
        bsdf_dict, overrides = _clip_reflectances(bsdf if bsdf is not None else scene_bsdf(scene.description))
        props["bsdf"] = mi.load_dict(bsdf_dict)
        m = scene.mesh
        self.smooth = bool(scene.smooth)
        obj = mi.Mesh("object", len(m.vertices), len(m.faces), props=props, has_vertex_normals=self.smooth)
        p = mi.traverse(obj)
        p["faces"] = mi.UInt32(np.asarray(m.faces, np.uint32).ravel())
        p["vertex_positions"] = mi.Float(np.asarray(m.vertices, np.float32).ravel())
        if self.smooth:
            p["vertex_normals"] = mi.Float(np.asarray(m.vertex_normals, np.float32).ravel())
        p.update()
        items["object"] = obj
        self.scene = mi.load_dict(items)
        self.params = mi.traverse(self.scene)
        for key, value in overrides.items():  # reflectances > 1, which construction refuses
            full = f"object.bsdf.{key}.value"
            if full not in self.params:
                raise LumimvsError(f"--renderer mitsuba: cannot set the BSDF's {key} to {value} (no parameter {full})")
            self.params[full] = mi.Color3f(*value)
        self.params.update()
        self._sensors: dict[tuple[int, int], Any] = {}
        self._theta = None

    def sensor(self, spp: int, stride: int = 1, crop: tuple[int, int, int, int] | None = None):
        key = (int(spp), int(stride), crop)
        if key not in self._sensors:
            if len(self._sensors) > 8:
                self._sensors.clear()
            self._sensors[key] = self.mi.load_dict(sensor_dict(self.rig, spp, stride, crop))
        return self._sensors[key]

    def set_theta(self, theta: float) -> None:
        """Turn the object to turntable angle ``theta`` (world = Rz(theta) object)."""
        if self._theta == theta:
            return
        R = rotation_z(theta)
        m = self.lumimvs_scene.mesh
        self.params["object.vertex_positions"] = self.mi.Float((np.asarray(m.vertices) @ R.T).astype(np.float32).ravel())
        if self.smooth:
            self.params["object.vertex_normals"] = self.mi.Float((np.asarray(m.vertex_normals) @ R.T).astype(np.float32).ravel())
        self.params.update()
        self._theta = theta

    def set_leds(self, values: np.ndarray) -> None:
        """LED values ``(L,)`` (a pattern's, in [0, 1]) -> emitted radiance ``E_l value_l / pitch^2``."""
        n = self.layout.leds_per_side
        rad = np.asarray(values, np.float64) * self.rig.leds.intensities / self.pitch**2
        power = np.array([rad[idx].sum() for idx, *_rest in self.faces])
        for f, (idx, *_rest) in enumerate(self.faces):
            tex = np.repeat(rad[idx].reshape(n, n, 1), 3, axis=2).astype(np.float32)  # rows: v, columns: u
            self.params[f"led{f}.emitter.radiance.data"] = self.mi.TensorXf(tex)
            # light samples go to the faces in proportion to their power (an unlit face gets none)
            self.params[f"led{f}.emitter.sampling_weight"] = float(power[f] / power.max()) if power.max() > 0 else 1.0
        self.params.update()

    def render(self, values: np.ndarray, theta: float, spp: int, seed: int = 0, stride: int = 1,
               crop: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """Radiance photo ``(H, W, 3)`` float32 (the ``crop`` window's, if given) under LED ``values``
        at turntable angle ``theta``."""
        self.set_theta(theta)
        self.set_leds(values)
        img = self.mi.render(self.scene, sensor=self.sensor(spp, stride, crop), spp=int(spp), seed=int(seed))
        return np.array(img, dtype=np.float32)


_CACHE: dict[tuple, MitsubaLightstage] = {}


def lightstage_for(scene, rig: Rig, max_depth: int) -> MitsubaLightstage:
    """One Mitsuba scene per (scene, rig, depth) in this process: building it costs seconds."""
    key = (id(scene), id(rig), int(max_depth))
    if key not in _CACHE:
        _CACHE.clear()
        _CACHE[key] = MitsubaLightstage(scene, rig, max_depth)
    return _CACHE[key]


def view_seed(seed: int, theta: float) -> int:
    """The sampler seed of a view: fixed by the capture seed and the turntable angle (resumable)."""
    return zlib.crc32(np.float64(theta).tobytes(), int(seed) & 0xFFFFFFFF) & 0x7FFFFFFF


def render_view(scene, rig: Rig, theta: float, W_photos: np.ndarray, cfg, pixel_stride: int = 1):
    """``simulate.render_view`` with the photos from Mitsuba (``cfg.spp`` samples per pixel); the
    ground truth (mask, depth, normals) from our ray casting, shared by both renderers."""
    spp = int(getattr(cfg, "spp", 64))
    if spp < 1:
        raise LumimvsError(f"--spp must be >= 1, got {spp}")
    stage = lightstage_for(scene, rig, int(getattr(cfg, "max_depth", 8)))
    mask, depth, normal = centre_ground_truth(scene, rig, theta, cast_centre_rays(scene, rig, theta, pixel_stride))
    seed = view_seed(cfg.seed, theta)
    photos = np.zeros(mask.shape + (3, W_photos.shape[1]), np.float32)
    crop = object_window(mask)
    if crop is not None:  # only the object reflects light: the rest of the film is black
        x0, y0, w, h = crop
        photos[y0:y0 + h, x0:x0 + w] = np.stack([stage.render(W_photos[:, k], theta, spp, seed, pixel_stride, crop)
                                                 for k in range(W_photos.shape[1])], axis=-1)
    n = 0 if crop is None else crop[2] * crop[3] * spp
    return ViewRender(photos, mask, depth, normal, int(n))


def object_window(mask: np.ndarray, margin: int = 3) -> tuple[int, int, int, int] | None:
    """``(x0, y0, width, height)`` of the mask's bounding box grown by ``margin`` pixels (edge pixels
    that the centre rays miss still see part of the object); ``None`` for an empty mask."""
    if not mask.any():
        return None
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    y0, y1 = max(0, rows[0] - margin), min(mask.shape[0], rows[-1] + 1 + margin)
    x0, x1 = max(0, cols[0] - margin), min(mask.shape[1], cols[-1] + 1 + margin)
    return int(x0), int(y0), int(x1 - x0), int(y1 - y0)
