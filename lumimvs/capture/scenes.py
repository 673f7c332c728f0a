"""Objects to photograph in the virtual lightstage: a shape, its placement, and a material field.

A scene is a JSON document (built-in ones are below, `lumimvs simulate --scene NAME`)::

    {"name": "glossy-blob",
     "shape": {"type": "blob", ...}  or  {"mesh": "path/to/mesh.obj"},   # OBJ, PLY, STL, GLB (trimesh)
     "size": 110,                 # largest bounding-box extent after scaling, mm
     "center": [0, 0, 45],        # bounding-box centre in the object frame, mm
     "smooth": true,              # interpolate vertex normals (false: flat faces)
     "material": {...}}

Materials are fields over the object's surface that give, per point, ``rho_d`` (RGB), ``rho_s``,
``alpha_x``, ``alpha_y`` and the tangent (the ``alpha_x`` direction):

* ``{"type": "uniform", "rho_d": [r, g, b], "rho_s": s, "alpha_x": ax, "alpha_y": ay}``
* ``{"type": "procedural", "seed": 1, "feature_mm": 15, "rho_d": {"min": [...], "max": [...]},
  "rho_s": {"min": a, "max": b}, "alpha_x": {...}, "alpha_y": {...} | "isotropic"}`` —
  smooth random variation (sums of random sinusoids of the object-frame position; roughness
  varies log-linearly).
* ``{"type": "regions", "axis": "z", "splits": [z1, z2], "regions": [material, material, ...]}``
  — bands along an object axis, each with its own material.
* ``{"type": "texture", "image": "albedo.png", "rho_s": ..., "alpha_x": ..., "alpha_y": ...}`` —
  ``rho_d`` from an sRGB 8-bit texture through the mesh's UV coordinates.

Any material may carry ``"coat_ior": eta`` (a plastic: a rough dielectric coat of that index over
the diffuse base, ``lumimvs.render.coat``) and ``"tangent": {"type": "azimuthal"}`` (brushed
around the object's z axis, the default) or ``{"type": "direction", "vector": [x, y, z]}``; the
tangent is projected into the surface's tangent plane.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from lumimvs.errors import FormatError, LumimvsError

BUILTIN_SCENES: dict[str, dict[str, Any]] = {
    # (a) glossy, uniform and textureless: ordinary MVS finds nothing to match
    "glossy-blob": {
        "name": "glossy-blob",
        "shape": {"type": "blob", "seed": 3, "bumps": 0.18},
        "size": 110, "center": [0, 0, 45],
        "material": {"type": "uniform", "rho_d": [0.25, 0.22, 0.2], "rho_s": 2.0, "alpha_x": 0.06, "alpha_y": 0.06},
    },
    # (b) brushed, anisotropic metal, brushed around the vertical axis
    "brushed-torus": {
        "name": "brushed-torus",
        "shape": {"type": "torus", "major_radius": 38, "minor_radius": 16, "tilt_deg": 20},
        "size": 115, "center": [0, 0, 40],
        "material": {"type": "uniform", "rho_d": [0.04, 0.04, 0.045], "rho_s": 6.0, "alpha_x": 0.02, "alpha_y": 0.25,
                     "tangent": {"type": "azimuthal"}},
    },
    # (c) spatially varying albedo and roughness
    "painted-egg": {
        "name": "painted-egg",
        "shape": {"type": "ellipsoid", "radii": [45, 38, 55]},
        "size": 115, "center": [0, 0, 45],
        "material": {"type": "procedural", "seed": 7, "feature_mm": 14,
                     "rho_d": {"min": [0.05, 0.08, 0.1], "max": [0.85, 0.6, 0.35]},
                     "rho_s": {"min": 0.1, "max": 3.0},
                     "alpha_x": {"min": 0.03, "max": 0.4}, "alpha_y": "isotropic"},
    },
    # (d) concave, self-shadowing
    "concave-bowl": {
        "name": "concave-bowl",
        "shape": {"type": "bowl", "outer_radius": 55, "height": 50, "wall": 5},
        "size": 115, "center": [0, 0, 30],
        "material": {"type": "regions", "axis": "z", "splits": [25],
                     "regions": [{"type": "uniform", "rho_d": [0.55, 0.35, 0.25], "rho_s": 0.8, "alpha_x": 0.12, "alpha_y": 0.12},
                                 {"type": "uniform", "rho_d": [0.3, 0.45, 0.6], "rho_s": 1.5, "alpha_x": 0.08, "alpha_y": 0.08}]},
    },
}
# the independent renderer's scenes (Mitsuba BSDFs; lumimvs/capture/mitsuba_scenes.py)
from lumimvs.capture.mitsuba_scenes import MITSUBA_SCENES  # noqa: E402

BUILTIN_SCENES.update(MITSUBA_SCENES)
DEFAULT_SCENE = "glossy-blob"


# ------------------------------------------------------------------ shapes
def _blob(seed: int = 0, bumps: float = 0.15, subdivisions: int = 5) -> trimesh.Trimesh:
    """A sphere with a smooth random radial displacement (no symmetry for MVS to exploit)."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    rng = np.random.default_rng(seed)
    v = m.vertices
    r = np.ones(len(v))
    for _ in range(6):
        w = rng.normal(size=3) * rng.uniform(1.0, 3.0)
        r += bumps / 3 * np.sin(v @ w + rng.uniform(0, 2 * np.pi))
    return trimesh.Trimesh(v * r[:, None], m.faces, process=False)


def _bowl(outer_radius=55.0, height=50.0, wall=5.0, sections=160) -> trimesh.Trimesh:
    """A bowl: a spherical-cap-like outer wall, an inner wall ``wall`` mm inside, a rounded rim."""
    t = np.linspace(0, 1, 40)
    outer = np.stack([outer_radius * np.sin(t * np.pi / 2) ** 0.8, height * (1 - np.cos(t * np.pi / 2))], 1)
    inner = np.stack([(outer_radius - wall) * np.sin(t * np.pi / 2) ** 0.8, wall + (height - wall) * (1 - np.cos(t * np.pi / 2))], 1)
    rim = np.array([[outer_radius - wall / 2, height + wall / 3]])
    profile = np.concatenate([[[0.0, 0.0]], outer[1:], rim, inner[::-1][:-1], [[0.0, wall]]])
    return trimesh.creation.revolve(profile, sections=sections)


def _make_shape(shape: dict, source) -> trimesh.Trimesh:
    kind = shape.get("type")
    try:
        if kind == "blob":
            return _blob(int(shape.get("seed", 0)), float(shape.get("bumps", 0.15)), int(shape.get("subdivisions", 5)))
        if kind == "ellipsoid":
            m = trimesh.creation.icosphere(subdivisions=int(shape.get("subdivisions", 5)), radius=1.0)
            m.apply_scale(np.asarray(shape.get("radii", [1, 1, 1]), dtype=float))
            return m
        if kind == "sphere":
            return trimesh.creation.icosphere(subdivisions=int(shape.get("subdivisions", 5)), radius=float(shape.get("radius", 50)))
        if kind == "torus":
            m = trimesh.creation.torus(major_radius=float(shape.get("major_radius", 38)),
                                       minor_radius=float(shape.get("minor_radius", 15)), major_sections=160, minor_sections=64)
            tilt = np.radians(float(shape.get("tilt_deg", 0)))
            m.apply_transform(trimesh.transformations.rotation_matrix(tilt, [1, 0, 0]))
            return m
        if kind == "bowl":
            return _bowl(float(shape.get("outer_radius", 55)), float(shape.get("height", 50)), float(shape.get("wall", 5)))
        if kind == "plane":
            s = float(shape.get("size", 100)) / 2
            v = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], float)
            return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)
    except (TypeError, ValueError) as e:
        raise FormatError(source, "shape", f"bad parameter ({e})") from None
    raise FormatError(source, "shape.type", f"unknown shape {kind!r} (blob, ellipsoid, sphere, torus, bowl, plane, or give 'mesh')")


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """A user mesh (OBJ, PLY, STL, GLB, ...) as one triangle mesh; clear errors for bad files."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, "no such mesh file")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as e:  # trimesh raises many types for unreadable files
        raise FormatError(path, None, f"not a readable mesh ({e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise FormatError(path, None, "contains no triangles")
    return mesh


# --------------------------------------------------------------- materials
@dataclass
class SurfaceMaterial:
    """Material values at ``P`` surface points."""

    rho_d: np.ndarray    # (P, 3)
    rho_s: np.ndarray    # (P,)
    alpha_x: np.ndarray  # (P,)
    alpha_y: np.ndarray  # (P,)
    tangent: np.ndarray  # (P, 3), unit, orthogonal to the normal
    coat_ior: np.ndarray | None = None  # (P,), 0 where uncoated; None: no coat anywhere

    def fresnel(self, sl=slice(None)):
        """The ``Fresnel`` of the points ``sl`` (``None`` without coats: the paper's Schlick)."""
        if self.coat_ior is None:
            return None
        from lumimvs.render.fresnel import Fresnel

        eta = self.coat_ior[sl]
        return Fresnel(np.full(len(eta), 0.04), eta, np.zeros(len(eta)), eta > 0)


def _num(d, key, source, where, default=None):
    v = d.get(key, default)
    if v is None:
        raise FormatError(source, f"{where}.{key}", "missing")
    arr = np.asarray(v, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise FormatError(source, f"{where}.{key}", f"must be finite and >= 0, got {v!r}")
    return arr


def _tangents(points: np.ndarray, normals: np.ndarray, spec: dict | None) -> np.ndarray:
    spec = spec or {"type": "azimuthal"}
    if spec.get("type") == "direction":
        t = np.broadcast_to(np.asarray(spec["vector"], dtype=np.float64), points.shape).copy()
    else:  # azimuthal: around the object's z axis
        t = np.stack([-points[:, 1], points[:, 0], np.zeros(len(points))], 1)
    t -= np.sum(t * normals, 1, keepdims=True) * normals
    norm = np.linalg.norm(t, axis=1, keepdims=True)
    # where the field is parallel to the normal (poles), any tangent will do
    fallback = np.cross(normals, np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    t = np.where(norm > 1e-6, t / np.maximum(norm, 1e-12), fallback / np.linalg.norm(fallback, axis=1, keepdims=True))
    return t


class Material:
    """A material field, built from its JSON description (validated, errors name the field)."""

    def __init__(self, desc: dict, source=None, where: str = "material", base_dir: Path | None = None):
        if not isinstance(desc, dict):
            raise FormatError(source, where, "expected an object")
        self.desc, self.source, self.where, self.base_dir = desc, source, where, base_dir
        self.kind = desc.get("type")
        self.coat = None
        if desc.get("coat_ior") is not None:
            from lumimvs.render.coat import ETA_GRID

            self.coat = float(_num(desc, "coat_ior", source, where))
            if not ETA_GRID[0] <= self.coat <= ETA_GRID[-1]:
                raise FormatError(source, f"{where}.coat_ior", f"must lie in [{ETA_GRID[0]:g}, {ETA_GRID[-1]:g}], got {self.coat:g}")
        if self.kind == "uniform":
            self.rho_d = _num(desc, "rho_d", source, where) * np.ones(3)
            self.rho_s = float(_num(desc, "rho_s", source, where))
            self.ax = float(_num(desc, "alpha_x", source, where))
            self.ay = float(_num(desc, "alpha_y", source, where, desc.get("alpha_x")))
            for k, v in (("alpha_x", self.ax), ("alpha_y", self.ay)):
                if v <= 0:
                    raise FormatError(source, f"{where}.{k}", "must be > 0")
        elif self.kind == "procedural":
            self.seed = int(desc.get("seed", 0))
            self.feature = float(desc.get("feature_mm", 15.0))
            for key in ("rho_d", "rho_s", "alpha_x"):
                r = desc.get(key)
                if not isinstance(r, dict) or "min" not in r or "max" not in r:
                    raise FormatError(source, f"{where}.{key}", "expected {'min': ..., 'max': ...}")
        elif self.kind == "regions":
            self.axis = {"x": 0, "y": 1, "z": 2}.get(desc.get("axis", "z"))
            if self.axis is None:
                raise FormatError(source, f"{where}.axis", "must be x, y or z")
            self.splits = np.asarray(desc.get("splits", []), dtype=float)
            regions = desc.get("regions", [])
            if len(regions) != len(self.splits) + 1:
                raise FormatError(source, f"{where}.regions", f"need {len(self.splits) + 1} regions for {len(self.splits)} splits")
            self.regions = [Material(r, source, f"{where}.regions[{i}]", base_dir) for i, r in enumerate(regions)]
        elif self.kind == "texture":
            from PIL import Image

            path = Path(desc.get("image", ""))
            path = path if path.is_absolute() or base_dir is None else base_dir / path
            if not path.is_file():
                raise FormatError(source, f"{where}.image", f"{path}: no such file")
            srgb = np.asarray(Image.open(path).convert("RGB"), dtype=np.float64) / 255.0
            self.texture = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)  # sRGB -> linear
            self.rho_s = float(_num(desc, "rho_s", source, where))
            self.ax = float(_num(desc, "alpha_x", source, where))
            self.ay = float(_num(desc, "alpha_y", source, where, desc.get("alpha_x")))
        else:
            raise FormatError(source, f"{where}.type", f"unknown material {self.kind!r} (uniform, procedural, regions, texture)")

    def _field(self, points, key: str, index: int, log: bool = False) -> np.ndarray:
        """Smooth random field in [min, max] (per channel for vectors)."""
        r = self.desc[key]
        lo, hi = np.asarray(r["min"], float), np.asarray(r["max"], float)
        rng = np.random.default_rng([self.seed, index])
        n_ch = max(lo.size, hi.size)
        out = np.empty((len(points), n_ch))
        for c in range(n_ch):
            w = rng.normal(size=(8, 3))
            w *= (2 * np.pi / self.feature) / np.linalg.norm(w, axis=1, keepdims=True) * rng.uniform(0.6, 1.4, (8, 1))
            s = np.sin(points @ w.T + rng.uniform(0, 2 * np.pi, 8)).mean(axis=1)
            u = np.clip(0.5 + 1.2 * s, 0, 1)  # mean of 8 sinusoids has std ~0.25: stretch to use the range
            a, b = np.broadcast_to(lo, (n_ch,))[c], np.broadcast_to(hi, (n_ch,))[c]
            out[:, c] = np.exp(np.log(a) + u * (np.log(b) - np.log(a))) if log else a + u * (b - a)
        return out if lo.size > 1 else out[:, 0]

    def evaluate(self, points: np.ndarray, normals: np.ndarray, uv: np.ndarray | None = None) -> SurfaceMaterial:
        """Material at object-frame ``points (P, 3)`` with unit ``normals (P, 3)``."""
        mat = self._evaluate(points, normals, uv)
        if self.coat is not None:
            mat.coat_ior = np.full(len(points), self.coat)
        return mat

    def _evaluate(self, points, normals, uv) -> SurfaceMaterial:
        P = len(points)
        tangent = _tangents(points, normals, self.desc.get("tangent"))
        if self.kind == "uniform":
            return SurfaceMaterial(np.tile(self.rho_d, (P, 1)), np.full(P, self.rho_s), np.full(P, self.ax),
                                   np.full(P, self.ay), tangent)
        if self.kind == "procedural":
            ax = self._field(points, "alpha_x", 2, log=True)
            ay = ax if self.desc.get("alpha_y", "isotropic") == "isotropic" else self._field(points, "alpha_y", 3, log=True)
            return SurfaceMaterial(np.broadcast_to(self._field(points, "rho_d", 0), (P, 3)).copy(),
                                   self._field(points, "rho_s", 1), ax, ay, tangent)
        if self.kind == "regions":
            region = np.searchsorted(self.splits, points[:, self.axis])
            out = SurfaceMaterial(np.zeros((P, 3)), np.zeros(P), np.zeros(P), np.zeros(P), np.zeros((P, 3)))
            for i, mat in enumerate(self.regions):
                sel = region == i
                if sel.any():
                    m = mat.evaluate(points[sel], normals[sel], None if uv is None else uv[sel])
                    for f in ("rho_d", "rho_s", "alpha_x", "alpha_y", "tangent"):
                        getattr(out, f)[sel] = getattr(m, f)
                    if m.coat_ior is not None:
                        out.coat_ior = np.zeros(P) if out.coat_ior is None else out.coat_ior
                        out.coat_ior[sel] = m.coat_ior
            return out
        # texture
        if uv is None:
            raise FormatError(self.source, f"{self.where}.image", "the mesh has no UV coordinates for a texture")
        h, w, _ = self.texture.shape
        px = np.clip((uv[:, 0] % 1.0) * (w - 1), 0, w - 1).round().astype(int)
        py = np.clip((1 - uv[:, 1] % 1.0) * (h - 1), 0, h - 1).round().astype(int)
        return SurfaceMaterial(self.texture[py, px], np.full(P, self.rho_s), np.full(P, self.ax), np.full(P, self.ay), tangent)


# ------------------------------------------------------------------ scenes
@dataclass
class Scene:
    """A placed mesh (object frame, mm) with its material field."""

    name: str
    mesh: trimesh.Trimesh
    material: Material
    smooth: bool
    description: dict

    def surface_at(self, points: np.ndarray, face_index: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Shading normals ``(P, 3)`` and UVs ``(P, 2)`` (or None) at points on the given faces."""
        tri = self.mesh.triangles[face_index]
        bary = trimesh.triangles.points_to_barycentric(tri, points)
        if self.smooth:
            vn = self.mesh.vertex_normals[self.mesh.faces[face_index]]
            n = np.einsum("pk,pkj->pj", bary, vn)
            n /= np.linalg.norm(n, axis=1, keepdims=True)
        else:
            n = self.mesh.face_normals[face_index]
        uv = None
        vis_uv = getattr(self.mesh.visual, "uv", None)
        if vis_uv is not None and len(vis_uv) == len(self.mesh.vertices):
            uv = np.einsum("pk,pkj->pj", bary, np.asarray(vis_uv)[self.mesh.faces[face_index]])
        return n, uv


def scene_names() -> list[str]:
    return list(BUILTIN_SCENES)


def load_scene(spec: str | Path | dict, working_volume: np.ndarray | None = None) -> Scene:
    """A built-in scene name, a scene JSON path, or a scene dict -> a placed ``Scene``."""
    base_dir = None
    if isinstance(spec, dict):
        desc, source = copy.deepcopy(spec), "<scene>"
    elif str(spec) in BUILTIN_SCENES:
        desc, source = copy.deepcopy(BUILTIN_SCENES[str(spec)]), f"<built-in scene {spec}>"
    elif not str(spec).strip():  # Path("") is ".", which would name the working directory
        raise LumimvsError(f"empty scene name; use a built-in scene ({', '.join(BUILTIN_SCENES)}) or a scene JSON file")
    else:
        path = Path(spec)
        if not path.is_file():
            raise FormatError(path, None, f"no such scene file, and not a built-in scene ({', '.join(BUILTIN_SCENES)})")
        try:
            desc = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise FormatError(path, None, f"not valid JSON ({e})") from None
        source, base_dir = path, path.parent
    if not isinstance(desc, dict) or "shape" not in desc or "material" not in desc:
        raise FormatError(source, None, "a scene needs 'shape' and 'material'")
    shape = desc["shape"]
    if not isinstance(shape, dict):
        raise FormatError(source, "shape", "expected an object")
    if "mesh" in shape:
        mp = Path(shape["mesh"])
        mesh = load_mesh(mp if mp.is_absolute() or base_dir is None else base_dir / mp)
    else:
        mesh = _make_shape(shape, source)
    size = float(desc.get("size", 110))
    center = np.asarray(desc.get("center", [0, 0, 45]), dtype=float)
    if size <= 0 or center.shape != (3,):
        raise FormatError(source, "size", "size must be > 0 and center three numbers")
    lo, hi = mesh.bounds
    mesh = mesh.copy()
    mesh.apply_translation(-(lo + hi) / 2)
    mesh.apply_scale(size / float(np.max(hi - lo)))
    mesh.apply_translation(center)
    if working_volume is not None:
        wlo, whi = working_volume
        radius = np.linalg.norm(mesh.vertices[:, :2], axis=1).max()
        r_lim = min(np.abs(wlo[:2]).min(), np.abs(whi[:2]).min())  # the cylinder the camera frames
        if radius > r_lim + 1e-6 or mesh.bounds[0, 2] < wlo[2] - 1e-6 or mesh.bounds[1, 2] > whi[2] + 1e-6:
            raise FormatError(source, "size", f"the placed object (radius {radius:.1f} mm, z {mesh.bounds[0, 2]:.1f}.."
                              f"{mesh.bounds[1, 2]:.1f}) leaves the working volume; make it smaller or move it")
    material = Material(desc["material"], source, "material", base_dir)
    return Scene(str(desc.get("name", Path(str(spec)).stem)), mesh, material, bool(desc.get("smooth", True)), desc)
