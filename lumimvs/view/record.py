"""A ``Scene`` as a rerun recording: saved as one ``.rrd`` file, or streamed to a live viewer.

Entities (object frame, mm, z up; a view ``NN`` is its position in ``capture.json``, as the
reconstruction's map files are named):

- ``world/cameras/NN``: every camera at its turntable pose (a pinhole frustum, static);
- ``world/camera``: the view of the ``view`` timeline (frustum with the photo on it), its
  ``photo``, ``features``, ``depth`` (a depth image, mm) and ``normal`` pictures below it;
- ``world/points``: the fused cloud (error-coloured with ``error_mm`` values when there is ground
  truth); ``world/mesh``: ``REC/mesh.ply`` (a capture: its ground-truth mesh);
- ``info``: a summary of the source, the counts and the colour scale.

The layout (a 3D view beside the four pictures of the current view) travels in the file as its
default blueprint. Scrub the ``view`` timeline to step through the cameras.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lumimvs.errors import LumimvsError
from lumimvs.io.files import atomic_path, check_writable
from lumimvs.view.scene import Scene

APP_ID = "lumimvs"
SUFFIX = ".rrd"
PICTURES = ("photo", "features", "depth", "normal")


def require_rerun():
    """The ``rerun`` module, or a ``LumimvsError`` that says how to install it (an optional extra)."""
    try:
        import rerun
    except ImportError:
        raise LumimvsError("lumimvs view needs the rerun viewer: pip install 'lumimvs[view]'") from None
    return rerun


def blueprint(scene: Scene):
    """The default layout: the 3D scene (without the 2D-only pictures) beside the current view's pictures."""
    import rerun.blueprint as rrb

    present = [p for p in PICTURES if p == "photo" or any(getattr(v, p) is not None for v in scene.views)]
    pictures = [rrb.Spatial2DView(name=p, origin="world/camera", contents=f"$origin/{p}") for p in present]
    hidden = [f"- world/camera/{p}" for p in PICTURES if p != "photo"]
    target = _centre(scene)
    # from behind and between the first two cameras: the object in the middle, the turntable's frusta around it
    away = sum(_camera_centre(T) - target for T in scene.cams[:2]) / len(scene.cams[:2])
    eye = rrb.EyeControls3D(position=target + 1.3 * away, look_target=target,
                            eye_up=[0.0, 0.0, 1.0])
    # the mesh starts hidden: it would cover the cloud and its error colours (one click in the blueprint panel shows it)
    overrides = {"world/mesh": rrb.EntityBehavior(visible=False)} if scene.points is not None else None
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(name="object frame (mm)", origin="world", contents=["+ world/**", *hidden],
                                           eye_controls=eye, overrides=overrides),
                         rrb.TextDocumentView(name="info", origin="info"), row_shares=[5, 1]),
            rrb.Grid(*pictures),
            column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"), rrb.TimePanel(state="collapsed"))


def log_scene(rec, scene: Scene) -> None:
    """Log every entity of ``scene`` into the recording stream ``rec``."""
    import rerun as rr

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    W, H = scene.size
    plane = 0.12 * float(np.linalg.norm(scene.capture.rig.camera.center))  # frusta a tenth of the camera distance deep
    depths = [im.depth[im.depth > 0] for im in scene.views if im.depth is not None and (im.depth > 0).any()]
    # one colour range for every view's depth (the 1-99 % depths), so that colours compare between views
    depth_range = [float(x) for x in np.percentile(np.concatenate(depths), [1, 99])] if depths else None
    for v, (T, im) in enumerate(zip(scene.cams, scene.views)):
        pose = _object_from_camera(rr, T)
        pinhole = rr.Pinhole(image_from_camera=scene.K, resolution=[W, H], camera_xyz=rr.ViewCoordinates.RDF,
                             image_plane_distance=plane)
        rec.log(f"world/cameras/{v:02d}", pose, pinhole, rr.TransformAxes3D(0.0), static=True)  # frusta, no axes
        rec.set_time("view", sequence=v)
        rec.log("world/camera", pose, pinhole, rr.TransformAxes3D(0.0))
        rec.log("world/camera/photo", rr.Image(im.photo).compress(jpeg_quality=90))
        if im.features is not None:
            rec.log("world/camera/features", rr.Image(im.features).compress(jpeg_quality=90))
        if im.depth is not None:
            rec.log("world/camera/depth", rr.DepthImage(im.depth, meter=1000.0, colormap="turbo",
                                                                 depth_range=depth_range))  # mm: 1000 per metre
        if im.normal is not None:
            rec.log("world/camera/normal", rr.Image(im.normal))
    if scene.points is not None:
        p = scene.points
        rec.log("world/points", rr.Points3D(p.xyz, colors=p.colors, radii=0.5 * scene.footprint()), static=True)
        if p.errors is not None:
            rec.log("world/points", rr.AnyValues(error_mm=p.errors), static=True)
    if scene.mesh is not None:
        m = scene.mesh
        rec.log("world/mesh", rr.Mesh3D(vertex_positions=m.xyz, triangle_indices=m.faces, vertex_colors=m.colors,
                                        vertex_normals=_vertex_normals(m.xyz, m.faces)), static=True)
    rec.log("info", rr.TextDocument(summary(scene), media_type=rr.MediaType.MARKDOWN), static=True)


def summary(scene: Scene) -> str:
    """Markdown: what is shown, the counts, the colours."""
    cap = scene.capture
    W, H = scene.size
    lines = [f"**{scene.kind}** `{scene.root}`: {len(scene.views)} views, {W} x {H} px, "
             f"capture `{cap.root}`" + (" (simulated: ground truth)" if scene.has_gt else "")]
    if scene.points is not None:
        colour = (f"coloured by distance to the true surface: green 0, yellow {scene.tau:g} mm, red >= {2 * scene.tau:g} mm"
                  if scene.points.errors is not None else "in their own colours")
        lines.append(f"points: {len(scene.points.xyz)} ({colour})")
    if scene.mesh is not None:
        what = "ground-truth mesh" if scene.kind == "capture" else "mesh"
        shown = ", hidden at first: show it in the blueprint panel" if scene.points is not None else ""
        lines.append(f"{what}: {len(scene.mesh.xyz)} vertices, {len(scene.mesh.faces)} faces (`{scene.mesh.path}`{shown})")
    lines += scene.notes
    return "\n\n".join(lines)


def save_recording(scene: Scene, path: str | Path, overwrite: bool = False) -> Path:
    """Write the recording of ``scene`` to ``path`` (``.rrd``) atomically; an existing file is
    refused without ``overwrite``."""
    path = Path(path)
    if path.suffix != SUFFIX:
        raise LumimvsError(f"--save {path}: a rerun recording ends in {SUFFIX} (the viewer opens files by their suffix)")
    check_writable(path, overwrite)
    rr = require_rerun()
    rec = rr.RecordingStream(APP_ID, recording_id=f"lumimvs-view-{scene.root.resolve()}")
    stream = rec.binary_stream()
    log_scene(rec, scene)
    rec.send_blueprint(blueprint(scene))
    rec.flush()
    data = stream.read()
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path


def show(scene: Scene, web: bool = False, port: int | None = None) -> str | None:
    """Stream ``scene`` to a live viewer: a native one (``rerun``'s own window), or with ``web`` a
    web viewer served on ``port`` (returns its address; the caller keeps the process alive)."""
    rr = require_rerun()
    rec = rr.RecordingStream(APP_ID)
    if web:
        url = rec.serve_grpc(default_blueprint=blueprint(scene))
        rr.serve_web_viewer(connect_to=url, web_port=port, open_browser=False)
        log_scene(rec, scene)
        return f"http://localhost:{port or 9090}/?url={url}"
    rec.spawn(default_blueprint=blueprint(scene))
    log_scene(rec, scene)
    rec.flush()
    return None


def _camera_centre(cam_from_object: np.ndarray) -> np.ndarray:
    return np.linalg.inv(np.asarray(cam_from_object, np.float64))[:3, 3]


def _centre(scene: Scene) -> np.ndarray:
    """Where the 3D view looks: the middle of the cloud (or mesh), else of the working volume."""
    for s in (scene.points, scene.mesh):
        if s is not None and len(s.xyz):
            return np.median(np.asarray(s.xyz, np.float64), axis=0)
    lo, hi = scene.capture.rig.working_volume
    return (np.asarray(lo, np.float64) + np.asarray(hi, np.float64)) / 2


def _object_from_camera(rr, cam_from_object: np.ndarray):
    T = np.linalg.inv(np.asarray(cam_from_object, np.float64))
    return rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])


def _vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, so that the viewer shades the mesh smoothly."""
    V64 = V.astype(np.float64)
    fn = np.cross(V64[F[:, 1]] - V64[F[:, 0]], V64[F[:, 2]] - V64[F[:, 0]])
    n = np.zeros_like(V64)
    for k in range(3):
        np.add.at(n, F[:, k], fn)
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)).astype(np.float32)
