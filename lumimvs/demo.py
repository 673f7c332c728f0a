"""``lumimvs demo``: simulate a built-in scene, reconstruct it with the learned features and the two
baselines, evaluate all three against the ground truth, and write a report with pictures.

Everything lands in one folder, and every stage resumes (the capture is cached, reconstructions
skip finished views), so a rerun only redraws the report::

    DIR/capture/                    the simulated capture (lumimvs.capture.simulate)
    DIR/<method>/points.ply         each method's reconstruction (lumimvs.pipeline), with metrics.json
    DIR/inputs.png, depth.png, clouds.png, errors.png
    DIR/features/mesh.ply           screened Poisson of the features' cloud, with mesh_metrics.json (lumimvs.mesh)
    DIR/view.rrd                    the features reconstruction for the rerun viewer (lumimvs view)
    DIR/report.md                   table and pictures; its last line is the JSON of benchmarks/quality.py
    DIR/demo.json                   the resolved configuration and the results

``run_scene`` is the reusable part (``benchmarks/quality.py`` calls it for every scene).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lumimvs.cli_config import check_bounds
from lumimvs.cli_types import NON_NEGATIVE, POSITIVE, SCALE, VIEWS, bounded
from lumimvs.errors import LumimvsError
from lumimvs.io.files import write_json_atomic, write_text_atomic
from lumimvs.view.figures import draw_clouds, draw_depths, draw_error_bars, draw_inputs

METHODS = ("features", "fullon", "albedo-normal")
"""The methods the demo runs by default (any registered one may be asked for: lumimvs.features.registry)."""


@dataclass
class DemoConfig:
    """What the demo simulates and how it reconstructs."""

    scene: str = "glossy-blob"
    """Built-in scene (``lumimvs simulate --list-scenes``); glossy-blob is textureless and shiny."""
    scale: float = bounded(0.125, SCALE)
    """Camera scale of the paper rig (0.125: 512 x 375 pixels, ~0.6 mm per pixel at the object)."""
    views: int | None = bounded(None, VIEWS)
    """Turntable views (None: the rig's, 24 for the paper rig)."""
    methods: tuple[str, ...] = METHODS
    """Reconstruction methods: the learned ``features`` and the ``fullon`` / ``albedo-normal`` baselines
    (or any registered method)."""
    model: str = "default"
    """Model whose patterns are photographed and whose features are matched."""
    taus: tuple[float, ...] = bounded((0.5, 1.0, 2.0), POSITIVE)
    """Evaluation thresholds, mm (the report's headline is 1 mm)."""
    window_radius: int | None = None
    """PatchMatch window radius (None: the PatchMatch default)."""
    num_iterations: int | None = None
    """PatchMatch iterations (None: the PatchMatch default)."""
    measurement_noise: float = bounded(0.0, NON_NEGATIVE)
    """Multiplicative N(1, sigma) noise on the rebuilt measurements (features method; the paper's robustness study)."""
    simulate: dict = field(default_factory=dict)
    """Extra ``SimulateConfig`` fields (e.g. ``{"shadows": False}`` for quick runs)."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def validate(self) -> None:
        """``LumimvsError`` naming the field for a value its command-line option would refuse (the
        fields' bounds: ``check_bounds``)."""
        if not self.taus:
            raise LumimvsError("DemoConfig: field 'taus': needs at least one threshold")
        check_bounds(self)


def reconstruct_config(cfg: DemoConfig, method: str):
    """The ``ReconstructConfig`` with which the demo (and ``benchmarks/quality.py``) runs ``method``."""
    from lumimvs.features.registry import get_method
    from lumimvs.features.transform import FeatureConfig
    from lumimvs.mvs.patchmatch import PatchMatchConfig
    from lumimvs.pipeline import ReconstructConfig

    pm = {}
    if cfg.window_radius is not None:
        pm["window_radius"] = cfg.window_radius
    if cfg.num_iterations is not None:
        pm["num_iterations"] = cfg.num_iterations
    learned = get_method(method).uses_model
    noise = cfg.measurement_noise if learned else 0.0
    return ReconstructConfig(features=FeatureConfig(method=method, model=cfg.model if learned else None,
                                                    measurement_noise=noise),
                             patchmatch=PatchMatchConfig(**pm))


def simulate_capture(cfg: DemoConfig, capture_dir: Path, progress: bool = True, overwrite: bool = False) -> Path:
    """The capture of ``cfg`` in ``capture_dir``: views already there are kept; a capture with other
    settings is an error unless ``overwrite``."""
    from lumimvs.capture.simulate import SimulateConfig
    from lumimvs.capture.simulate import run as simulate

    sim = SimulateConfig(scene=cfg.scene, scale=cfg.scale, views=cfg.views, model=cfg.model, **cfg.simulate)
    return simulate(sim, capture_dir, overwrite=overwrite, progress=progress)


def run_scene(cfg: DemoConfig, capture_dir: Path, rec_root: Path, progress: bool = True,
              suffix: str = "", overwrite: bool = False) -> dict:
    """Reconstruct and evaluate every method of ``cfg`` on a capture.

    Returns ``{method: {"accuracy": [...], "completeness": [...], "fscore": [...], "taus": [...],
    "n_points": n, "points": path, "seconds": s}}`` (fractions per tau of ``cfg.taus``).
    """
    from lumimvs.evaluate.against_gt import evaluate_reconstruction
    from lumimvs.features.registry import get_method
    from lumimvs.pipeline import run as reconstruct

    out = {}
    for method in cfg.methods:
        get_method(method)  # an unknown name fails before any work
        rec = rec_root / (method + suffix)
        t0 = time.perf_counter()
        ply = reconstruct(reconstruct_config(cfg, method), capture_dir, rec, overwrite=overwrite, progress=progress)
        seconds = time.perf_counter() - t0
        # the reconstruction was checked against its inputs above: its evaluation is redone with it
        m = evaluate_reconstruction(ply, capture_dir, list(cfg.taus), out_dir=rec, overwrite=True)
        out[method] = {"accuracy": m["accuracy"], "completeness": m["completeness"], "fscore": m["fscore"],
                       "taus": list(cfg.taus), "n_points": m["n_points"], "points": str(ply), "seconds": seconds}
    return out


def headline(results: dict, tau: float = 1.0) -> dict:
    """``{method: {"accuracy", "completeness", "fscore"}}`` at ``tau`` (one of the evaluated taus)."""
    out = {}
    for method, r in results.items():
        i = [float(t) for t in r["taus"]].index(float(tau))
        out[method] = {k: float(r[k][i]) for k in ("accuracy", "completeness", "fscore")}
    return out


def results_table(results: dict) -> str:
    """Markdown: one row per method, accuracy / completeness / F-score in % at every tau."""
    taus = next(iter(results.values()))["taus"]
    head = "| method | points | " + " | ".join(f"acc / comp / F @ {t:g} mm" for t in taus) + " |"
    rows = [head, "|---|---|" + "---|" * len(taus)]
    for method, r in results.items():
        cells = [f"{100 * a:.1f} / {100 * c:.1f} / {100 * f:.1f}" for a, c, f in zip(r["accuracy"], r["completeness"], r["fscore"])]
        rows.append(f"| {method} | {r['n_points']} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


# ----------------------------------------------------------------------------- mesh and viewer
MESH_DEPTH = 8
"""Poisson depth of the demo's mesh: cells of ~0.5 mm over the object, about a pixel's footprint at 512 x 375."""


def mesh_sample_spacing(taus) -> float:
    """Spacing (mm) of the mesh samples its accuracy is measured on: half the smallest tau (0.25 mm at the
    default taus). The evaluation's own default, a fifth of it, made the demo's mesh step minutes long."""
    return min(float(t) for t in taus) / 2


def mesh_and_metrics(rec: Path, capture_dir: Path, taus, overwrite: bool = False) -> dict | None:
    """``REC/mesh.ply`` and its metrics against the ground truth (``evaluate.mesh_metrics``) beside the
    cloud's (``REC/metrics.json``); ``None`` without pymeshlab (the ``mesh`` extra). Both are redone
    only when ``points.ply`` has other bytes than those they were made from (``REC/mesh_metrics.json``
    records its hash): a rerun rewrites the same cloud, and the mesh's evaluation is most of the demo's
    time on a small capture."""
    try:
        from lumimvs.mesh.poisson import poisson_mesh, write_mesh_ply
    except ImportError:
        return None
    from lumimvs.evaluate.mesh_metrics import evaluate_mesh_against_capture
    from lumimvs.io.ply import read_points_ply
    from lumimvs.io.provenance import file_sha256

    t0 = time.perf_counter()
    ply, mesh, mpath = rec / "points.ply", rec / "mesh.ply", rec / "mesh_metrics.json"
    spacing, points_sha = mesh_sample_spacing(taus), file_sha256(ply)
    old = json.loads(mpath.read_text()) if mpath.is_file() and mesh.is_file() and not overwrite else {}
    if old.get("points_sha256") != points_sha:
        try:
            V, F = poisson_mesh(*read_points_ply(ply), depth=MESH_DEPTH)
        except ImportError:  # pymeshlab is imported when the mesh is made
            return None
        write_mesh_ply(mesh, V, F)
        old = {}
    if old.get("tau") == [float(t) for t in taus] and old.get("spacing") == spacing:
        m = old  # the mesh has not changed since it was measured
    else:
        m = evaluate_mesh_against_capture(mesh, capture_dir, list(taus), spacing=spacing)
        m.update(spacing=spacing, points_sha256=points_sha)
        write_json_atomic(mpath, m)
    cloud = json.loads((rec / "metrics.json").read_text())
    return {"mesh": str(mesh), "mesh_metrics": m, "cloud_chamfer": cloud["chamfer"], "seconds": time.perf_counter() - t0}


def save_viewer(rec: Path, out: Path) -> tuple[Path | None, float]:
    """The reconstruction as a rerun recording (``lumimvs view REC --save OUT``); ``None`` without rerun."""
    try:
        import rerun  # noqa: F401
    except ImportError:
        return None, 0.0
    from lumimvs.view.record import save_recording
    from lumimvs.view.scene import load_scene

    t0 = time.perf_counter()
    return save_recording(load_scene(rec), out, overwrite=True), time.perf_counter() - t0


def surface_table(results: dict, mesh: dict) -> str:
    """Markdown: the features cloud and its mesh at every tau, and their Chamfer distances."""
    r, m = results["features"], mesh["mesh_metrics"]
    head = "| features | " + " | ".join(f"acc / comp / F @ {t:g} mm" for t in r["taus"]) + " | Chamfer, mm |"
    rows = [head, "|---|" + "---|" * (len(r["taus"]) + 1)]
    for name, x, ch in (("point cloud", r, mesh["cloud_chamfer"]), ("mesh (Poisson)", m, m["chamfer"])):
        cells = [f"{100 * a:.1f} / {100 * c:.1f} / {100 * f:.1f}" for a, c, f in zip(x["accuracy"], x["completeness"], x["fscore"])]
        rows.append(f"| {name} | " + " | ".join(cells) + f" | {ch:.3f} |")
    return "\n".join(rows)


# ----------------------------------------------------------------------------------- the demo
def quality_json(scene: str, results: dict, tau: float = 1.0) -> dict:
    """The JSON line of ``benchmarks/quality.py`` for one scene."""
    return {"tau": tau, "results": {scene: headline(results, tau)}}


def run_demo(out: str | Path, cfg: DemoConfig | None = None, progress: bool = True, overwrite: bool = False) -> Path:
    """The whole demo into ``out``; returns the path of ``report.md``. Reruns resume finished work;
    ``overwrite`` recomputes everything."""
    from lumimvs.io.files import check_output_dir

    cfg = cfg or DemoConfig()
    cfg.validate()
    out = check_output_dir(out)  # created by the capture (nothing is written if the configuration is bad)
    t0 = time.perf_counter()
    capture_dir = simulate_capture(cfg, out / "capture", progress, overwrite)
    t_sim = time.perf_counter() - t0
    results = run_scene(cfg, capture_dir, out, progress, overwrite=overwrite)
    tau = 1.0 if 1.0 in cfg.taus else cfg.taus[0]
    pics = {
        "inputs": draw_inputs(capture_dir, out, cfg.methods, out / "inputs.png"),
        "depth": draw_depths(capture_dir, out, cfg.methods, out / "depth.png"),
        "clouds": draw_clouds(capture_dir, results, out / "clouds.png", tau),
        "errors": draw_error_bars(results, out / "errors.png"),
    }
    mesh, viewer, t_view = None, None, 0.0
    if "features" in results:
        mesh = mesh_and_metrics(out / "features", capture_dir, cfg.taus, overwrite)
        viewer, t_view = save_viewer(out / "features", out / "view.rrd")
    total = time.perf_counter() - t0
    line = json.dumps(quality_json(cfg.scene, results, tau))
    from lumimvs.capture.format import load_capture

    cap = load_capture(capture_dir)
    lines = [
        f"# lumimvs demo: {cfg.scene}",
        "",
        f"A virtual lightstage capture of the built-in scene `{cfg.scene}` ({cap.num_views} turntable views, "
        f"{cap.image.width} x {cap.image.height} pixels, ~{_footprint(cap):.2f} mm per pixel at the object), "
        f"reconstructed three ways through the same PatchMatch stereo and fusion (for the learned features the "
        f"matching cost also compares the windows' mean values, which are the same in every view by "
        f"construction; the photos keep COLMAP's NCC), and compared with the "
        f"ground-truth surface. Accuracy: share of reconstructed points within tau of the true surface; "
        f"completeness: share of the visible true surface within tau of a reconstructed point.",
        "",
        results_table(results),
        "",
        f"Times: capture {t_sim:.0f} s (0 when cached), " + ", ".join(f"{m} {r['seconds']:.0f} s" for m, r in results.items())
        + f"; total {total:.0f} s.",
        "",
        "## What each method matches", "", f"![inputs]({pics['inputs'].name})", "",
        "## Depth maps", "", f"![depth]({pics['depth'].name})", "",
        f"## Point clouds, coloured by error (0 .. {2 * tau:g} mm)", "", f"![clouds]({pics['clouds'].name})", "",
        "## Accuracy and completeness", "", f"![errors]({pics['errors'].name})", "",
        *_mesh_and_viewer_lines(results, mesh, viewer, t_view),
        "Point clouds (PLY, object frame, mm): " + ", ".join(f"`{Path(r['points']).relative_to(out)}`" for r in results.values()),
        "",
        line,
    ]
    report = write_text_atomic(out / "report.md", "\n".join(lines) + "\n")
    write_json_atomic(out / "demo.json", {"config": cfg.to_dict(), "results": results, "seconds": total,
                                          "capture_seconds": t_sim, "mesh": mesh, "viewer_seconds": t_view,
                                          "viewer": None if viewer is None else str(viewer)})
    print(results_table(results))
    print(f"wrote {report} ({total:.0f} s)")
    print(line)
    return report


def _mesh_and_viewer_lines(results: dict, mesh: dict | None, viewer: Path | None, t_view: float) -> list[str]:
    if "features" not in results:
        return []
    lines = ["## The features' surface", ""]
    if mesh is None:
        lines += ["No mesh: `pip install 'lumimvs[mesh]'` (pymeshlab) and rerun the demo.", ""]
    else:
        lines += [f"Screened Poisson (`lumimvs mesh --depth {MESH_DEPTH}`) of the fused cloud, measured by "
                  "`lumimvs.evaluate.mesh_metrics` (accuracy on area-weighted samples of the mesh) beside the cloud; "
                  f"{mesh['seconds']:.0f} s with its evaluation.", "", surface_table(results, mesh), "",
                  "Mesh (PLY, object frame, mm): `features/mesh.ply`.", ""]
    if viewer is None:
        lines += ["No viewer recording: `pip install 'lumimvs[view]'` (rerun) and rerun the demo.", ""]
    else:
        lines += [f"In 3D: [`{viewer.name}`]({viewer.name}) (cameras, photos, features, depth and normal maps, the cloud "
                  f"coloured by error, the mesh; written in {t_view:.0f} s): open it with `rerun {viewer.name}`.", ""]
    return lines


def _footprint(cap) -> float:
    cam = cap.rig.camera
    return float(np.linalg.norm(cam.center)) / float(cam.K[0, 0])
