"""Reader of the DiLiGenT-MV benchmark (Li et al., TIP 2020) in its official on-disk layout.

Layout read (and nothing else; ``docs/formats.md``, "DiLiGenT-MV")::

    ROOT/mvpmsData/<obj>PNG/          (ROOT may also be the mvpmsData folder itself)
        Calib_Results.mat             KK (3x3 intrinsics), Rc_1..Rc_V (3x3), Tc_1..Tc_V (3x1):
                                      x_cam = Rc_i x_world + Tc_i, OpenCV camera frame, mm
                                      (Bouguet's toolbox: pixel centres at integer coordinates);
                                      an optional kc (5 distortion coefficients, OpenCV order)
        mesh_Gt.ply                   ground-truth mesh, world frame, mm
        view_01 .. view_V/            V consecutive views (the benchmark has 20)
            001.png .. 096.png        16-bit RGB photos, one per light
            mask.png                  object mask (any bit depth, grey or RGB; non-zero = object)
            light_directions.txt      96 x 3 unit vectors towards the lights, in the photometric-
                                      stereo camera frame: x right, y up, z towards the camera
            light_intensities.txt     96 x 3 RGB intensities; photos are divided by them

The DiLiGenT world frame is the frame of the ground truth, i.e. lumimvs's *object* frame; the
cameras are per view (``cam_from_object``). Light directions are converted to the OpenCV camera
frame (x right, y down, z forward) here and only here: ``(x, y, z) -> (x, -y, -z)``.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lumimvs.errors import FormatError, LumimvsError
from lumimvs.io.images import MAX_PIXELS, png_header

N_LIGHTS = 96
PHOTO_MAX = 65535.0
CALIB_FILE = "Calib_Results.mat"
MESH_FILE = "mesh_Gt.ply"
LIGHT_DIR_FILE = "light_directions.txt"
LIGHT_INT_FILE = "light_intensities.txt"
MASK_FILE = "mask.png"
#: The photometric-stereo frame (x right, y up, z towards the camera) -> OpenCV (x right, y down, z forward).
PS_TO_OPENCV = np.diag([1.0, -1.0, -1.0])
#: R R^T may deviate from I by this much (max abs entry) before it is re-orthonormalised with a warning;
#: below it the stored matrix is kept bit for bit.
ORTHO_KEEP = 1e-9
#: Beyond this deviation (or with det < 0) the matrix is not a rotation: an error, not a repair.
ORTHO_REPAIR = 1e-2


class RotationWarning(UserWarning):
    """A calibration rotation was re-orthonormalised."""


def photo_name(light: int) -> str:
    """File name of the photo under light ``light`` (0-based): ``001.png`` .. ``096.png``."""
    return f"{light + 1:03d}.png"


def view_dir_name(view: int) -> str:
    """Folder of view ``view`` (0-based): ``view_01`` ...."""
    return f"view_{view + 1:02d}"


def ps_to_opencv(d: np.ndarray) -> np.ndarray:
    """Directions ``(..., 3)`` in the photometric-stereo camera frame -> the OpenCV camera frame.

    The map is its own inverse, so it also converts back.
    """
    return np.asarray(d, dtype=np.float64) @ PS_TO_OPENCV.T


@dataclass
class DiligentView:
    """One view: camera pose, lights (OpenCV camera frame) and its files."""

    index: int                    # 0-based; the folder is view_{index+1:02d}
    directory: Path
    R: np.ndarray                 # (3, 3) cam_from_object rotation
    t: np.ndarray                 # (3,) cam_from_object translation, mm
    light_dirs: np.ndarray        # (96, 3) unit, OpenCV camera frame, towards the lights
    light_intensities: np.ndarray  # (96, 3) RGB

    @property
    def cam_from_object(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T

    @property
    def center(self) -> np.ndarray:
        """Camera centre in the object (DiLiGenT world) frame, mm."""
        return -self.R.T @ self.t

    def photo_path(self, light: int) -> Path:
        return self.directory / photo_name(light)

    @property
    def mask_path(self) -> Path:
        return self.directory / MASK_FILE


@dataclass
class DiligentObject:
    """One object of DiLiGenT-MV, validated on opening (``open_object``)."""

    name: str
    directory: Path
    K: np.ndarray                 # (3, 3)
    dist: np.ndarray              # (5,) OpenCV (k1, k2, p1, p2, k3); zeros when Calib_Results.mat has no kc
    width: int
    height: int
    views: list[DiligentView] = field(default_factory=list)

    @property
    def num_views(self) -> int:
        return len(self.views)

    @property
    def mesh_path(self) -> Path:
        return self.directory / MESH_FILE

    def camera(self, view: int):
        """``lumimvs.rig.camera.Camera`` of ``view`` whose world frame is the object frame."""
        from lumimvs.rig.camera import Camera

        return Camera(self.width, self.height, self.K.copy(), self.views[view].cam_from_object, self.dist.copy())

    def raw_photos(self, view: int, lights=None) -> np.ndarray:
        """``(n, H, W, 3)`` uint16 photos of ``view`` under ``lights`` (0-based indices; default all), as stored."""
        from lumimvs.io.images import read_png

        v = self.views[view]
        idx = range(N_LIGHTS) if lights is None else [int(i) for i in lights]
        out = np.empty((len(idx), self.height, self.width, 3), np.uint16)
        for j, li in enumerate(idx):
            img = read_png(v.photo_path(li), (self.width, self.height))
            _check_photo_array(v.photo_path(li), img, self.width, self.height)
            out[j] = img
        return out

    def photos(self, view: int, lights=None) -> np.ndarray:
        """``(n, H, W, 3)`` float32: the photos scaled to [0, 1] and divided by each light's RGB intensity."""
        idx = np.arange(N_LIGHTS) if lights is None else np.asarray(lights, dtype=int)
        raw = self.raw_photos(view, idx).astype(np.float32) / np.float32(PHOTO_MAX)
        return raw / self.views[view].light_intensities[idx][:, None, None, :].astype(np.float32)

    def mask(self, view: int) -> np.ndarray:
        """``(H, W)`` bool object mask of ``view``."""
        from lumimvs.io.images import read_image

        p = self.views[view].mask_path
        m = read_image(p, (self.width, self.height))
        if m.shape[:2] != (self.height, self.width):
            raise FormatError(p, None, f"mask is {m.shape[1]} x {m.shape[0]}, the photos are {self.width} x {self.height}")
        return (m.reshape(self.height, self.width, -1) > 0).any(axis=2)

    def mesh(self):
        """The ground-truth mesh (``trimesh.Trimesh``, object frame, mm)."""
        from lumimvs.capture.scenes import load_mesh

        return load_mesh(self.mesh_path)

    def view_angles(self) -> tuple[np.ndarray, np.ndarray]:
        """Turntable angles of the views and the turntable axis, derived from the camera poses.

        The object-frame rotation from view 1 to view i is ``M_i = Rc_1^T Rc_i``; on a turntable all
        ``M_i`` share one axis ``a``. ``a`` is the sign-aligned mean of their rotation vectors, and
        ``theta_i`` the signed angle of ``M_i`` about ``a`` in ``[0, 2 pi)``; the sign of ``a`` makes
        view 2's angle the smaller one (``theta_2 < pi``). Returns
        ``(theta (V,), axis (3,))``; the network's view specification is ``[cos theta, sin theta]``.
        """
        return turntable_angles([v.R for v in self.views])

    def view_specs(self) -> np.ndarray:
        """``(V, 2)`` view specifications ``[cos theta_i, sin theta_i]`` (see ``view_angles``)."""
        th, _ = self.view_angles()
        return np.stack([np.cos(th), np.sin(th)], -1)


def turntable_angles(rotations: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Angles ``theta_i`` and axis of the relative rotations ``R_1^T R_i`` (see ``DiligentObject.view_angles``)."""
    from scipy.spatial.transform import Rotation

    R1 = rotations[0]
    vecs = np.stack([Rotation.from_matrix(R1.T @ R).as_rotvec() for R in rotations])
    norms = np.linalg.norm(vecs, axis=1)
    if len(vecs) < 2 or norms.max() < 1e-9:
        return np.zeros(len(rotations)), np.array([0.0, 0.0, 1.0])
    ref = vecs[np.argmax(norms)]
    signs = np.where(vecs @ ref >= 0, 1.0, -1.0)
    axis = (vecs * signs[:, None]).sum(0)
    axis /= np.linalg.norm(axis)
    # the axis' sign is not in the rotations themselves: take the one that turns view 1 -> view 2
    # by less than half a turn in the positive sense (views are taken in one turning direction)
    if vecs[1] @ axis < 0:
        axis = -axis
    # rotation vectors have angles in [0, pi]; their projection on the axis gives the signed angle
    theta = np.mod(vecs @ axis, 2 * np.pi)
    return theta, axis


# ------------------------------------------------------------------ parsing
def _check_photo_array(path: Path, img: np.ndarray, width: int, height: int) -> None:
    if img.dtype != np.uint16:
        raise FormatError(path, None, f"{8 * img.dtype.itemsize}-bit photo; DiLiGenT-MV photos are 16-bit RGB")
    if img.ndim != 3 or img.shape[2] != 3:
        raise FormatError(path, None, f"photo has shape {img.shape}; DiLiGenT-MV photos are 16-bit RGB")
    if img.shape[:2] != (height, width):
        raise FormatError(path, None, f"photo is {img.shape[1]} x {img.shape[0]}, expected {width} x {height}")


def _read_matrix_txt(path: Path, what: str) -> np.ndarray:
    if not path.is_file():
        raise FormatError(path, None, f"no such file ({what})")
    try:
        rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
        arr = np.array([[float(x) for x in r] for r in rows], dtype=np.float64)
    except (ValueError, UnicodeDecodeError) as e:
        raise FormatError(path, None, f"not a table of numbers ({e})") from None
    if arr.ndim != 2 or arr.shape != (N_LIGHTS, 3):
        got = f"{len(rows)} lines" if arr.ndim != 2 else f"{arr.shape[0]} lines of {arr.shape[1]} numbers"
        raise FormatError(path, None, f"expected {N_LIGHTS} lines of 3 numbers ({what}), got {got}")
    if not np.all(np.isfinite(arr)):
        raise FormatError(path, None, "contains non-finite numbers")
    return arr


def _rotation(path: Path, key: str, R) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise FormatError(path, key, f"expected a finite 3 x 3 rotation, got shape {R.shape}")
    dev = float(np.abs(R @ R.T - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if dev > ORTHO_REPAIR or det <= 0:
        raise FormatError(path, key, f"not a rotation (max |R R^T - I| = {dev:.3g}, det = {det:.4g})")
    if dev > ORTHO_KEEP:
        # the nearest rotation in the Frobenius norm (polar decomposition through the SVD)
        U, _, Vt = np.linalg.svd(R)
        R = U @ Vt
        warnings.warn(f"{path}: {key} is not orthonormal (max |R R^T - I| = {dev:.3g}); "
                      "using the nearest rotation", RotationWarning, stacklevel=3)
    return R


def _load_calib(path: Path) -> dict:
    import scipy.io

    if not path.is_file():
        raise FormatError(path, None, "no such file (the camera calibration)")
    try:
        mat = scipy.io.loadmat(str(path))
    except Exception as e:  # scipy raises ValueError, TypeError, MatReadError, ... for bad files
        raise FormatError(path, None, f"not a readable MATLAB file ({type(e).__name__}: {e})") from None
    if "KK" not in mat:
        raise FormatError(path, "KK", "missing (the camera intrinsics)")
    return mat


def _resolve_object_dir(root: str | Path, name: str) -> Path:
    root = Path(root)
    if not root.is_dir():
        raise LumimvsError(f"{root}: no such folder (the DiLiGenT-MV root, which holds mvpmsData/)")
    folder = f"{name}PNG"
    for cand in (root / "mvpmsData" / folder, root / folder):
        if cand.is_dir():
            return cand
    base = root / "mvpmsData" if (root / "mvpmsData").is_dir() else root
    have = sorted(p.name[:-3] for p in base.glob("*PNG") if p.is_dir())
    raise LumimvsError(f"{base / folder}: no such folder (objects here: {', '.join(have) or 'none'})")


def list_objects(root: str | Path) -> list[str]:
    """Object names under a DiLiGenT-MV root (folders ``<obj>PNG``)."""
    root = Path(root)
    base = root / "mvpmsData" if (root / "mvpmsData").is_dir() else root
    return sorted(p.name[:-3] for p in base.glob("*PNG") if p.is_dir())


def open_object(root: str | Path, name: str, check_photos: bool = True) -> DiligentObject:
    """Open and validate one object of a DiLiGenT-MV root.

    Every file is checked before anything is computed: the calibration (``KK``, one ``Rc_i``/``Tc_i``
    per view folder), the mesh's presence, per view both light files, the mask, and (with
    ``check_photos``) the header of every photo (16-bit RGB, one size for all). Raises
    ``FormatError`` / ``LumimvsError`` naming the file and the problem.
    """
    d = _resolve_object_dir(root, name)
    calib_path = d / CALIB_FILE
    mat = _load_calib(calib_path)
    K = np.asarray(mat["KK"], dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 \
            or np.any(K[1, :2] != [0, K[1, 1]]) or np.any(K[2] != [0, 0, 1]):
        raise FormatError(calib_path, "KK", "must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    dist = np.zeros(5)
    if "kc" in mat:
        kc = np.asarray(mat["kc"], dtype=np.float64).reshape(-1)
        if kc.size != 5 or not np.all(np.isfinite(kc)):
            raise FormatError(calib_path, "kc", f"expected 5 finite distortion coefficients, got {kc.size}")
        dist = kc

    # views: view_01, view_02, ... consecutive; the calibration must have Rc_i/Tc_i for each
    found = sorted(int(m.group(1)) for p in d.iterdir() if p.is_dir() and (m := re.fullmatch(r"view_(\d{2})", p.name)))
    if not found:
        raise FormatError(d / "view_01", None, "no such folder (no view_NN folders)")
    n_views = max(found)
    missing = sorted(set(range(1, n_views + 1)) - set(found))
    if missing:
        raise FormatError(d / f"view_{missing[0]:02d}", None, f"no such folder (views must be consecutive; have {len(found)} of 1..{n_views})")
    n_cal = 0
    while f"Rc_{n_cal + 1}" in mat:
        n_cal += 1
    if n_cal < n_views:
        raise FormatError(calib_path, f"Rc_{n_cal + 1}", f"missing: the folder has {n_views} views, the calibration {n_cal}")
    if n_cal > n_views:
        raise FormatError(d / view_dir_name(n_views), None, f"no such folder: the calibration has {n_cal} views, the folder {n_views}")
    if n_views < 2:
        raise FormatError(d, None, "multi-view data needs at least two views")

    obj = DiligentObject(name, d, K, dist, 0, 0)
    if not obj.mesh_path.is_file():
        raise FormatError(obj.mesh_path, None, "no such file (the ground-truth mesh)")
    size = None
    for i in range(n_views):
        vdir = d / view_dir_name(i)
        R = _rotation(calib_path, f"Rc_{i + 1}", mat[f"Rc_{i + 1}"])
        if f"Tc_{i + 1}" not in mat:
            raise FormatError(calib_path, f"Tc_{i + 1}", "missing")
        t = np.asarray(mat[f"Tc_{i + 1}"], dtype=np.float64).reshape(-1)
        if t.size != 3 or not np.all(np.isfinite(t)):
            raise FormatError(calib_path, f"Tc_{i + 1}", f"expected 3 finite numbers, got {t.size}")
        ld_path = vdir / LIGHT_DIR_FILE
        ld = _read_matrix_txt(ld_path, "light directions")
        norm = np.linalg.norm(ld, axis=1)
        if np.any(np.abs(norm - 1) > 0.05):
            bad = int(np.argmax(np.abs(norm - 1)))
            raise FormatError(ld_path, f"line {bad + 1}", f"not a unit direction (length {norm[bad]:.4g})")
        li_path = vdir / LIGHT_INT_FILE
        li = _read_matrix_txt(li_path, "light intensities")
        if np.any(li <= 0):
            bad = int(np.argmin(li.min(axis=1)))
            raise FormatError(li_path, f"line {bad + 1}", "intensities must be positive")
        obj.views.append(DiligentView(i, vdir, R, t, ps_to_opencv(ld / norm[:, None]), li))
        if not (vdir / MASK_FILE).is_file():
            raise FormatError(vdir / MASK_FILE, None, "no such file (the object mask)")
        paths = [vdir / photo_name(k) for k in range(N_LIGHTS)] if check_photos else [vdir / photo_name(0)]
        for p in paths:
            head = png_header(p)
            w, h = head.width, head.height
            if head.bit_depth != 16 or head.color_type != 2:
                raise FormatError(p, None, f"{head.bit_depth}-bit PNG with {head.planes} channel(s); DiLiGenT-MV photos "
                                  "are 16-bit RGB")
            if size is None:
                size = (w, h)
            elif (w, h) != size:
                raise FormatError(p, None, f"photo is {w} x {h}, the first photo is {size[0]} x {size[1]}")
    obj.width, obj.height = size
    if not 1 <= size[0] * size[1] <= MAX_PIXELS:
        raise FormatError(obj.views[0].photo_path(0), None, f"photo header says {size[0]} x {size[1]} pixels "
                          f"(1 to {MAX_PIXELS} accepted)")
    for j in range(1, n_views):
        for i in range(j):
            a, b = obj.views[i], obj.views[j]
            if np.abs(a.R - b.R).max() < 1e-9 and np.abs(a.center - b.center).max() < 1e-6:
                raise FormatError(calib_path, f"Rc_{j + 1}", f"view {j + 1} has the same pose (Rc, Tc) as view {i + 1}: "
                                  "two photos of one pose give the stereo nothing (a copied calibration?)")
    return obj
