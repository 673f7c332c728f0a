"""How well a view's matching cost pins the true depth: a depth sweep at the ground-truth planes.

At a grid of ground-truth pixels of a simulated capture, the PatchMatch cost of the reconstruction
(its feature maps, masks, source views and cost settings) is evaluated for the true plane moved
along the camera axis by a set of offsets, and the offset with the lowest cost is kept. The share of
pixels whose best offset is within ``tau`` of zero says how often the cost alone puts the surface
in the right place; ``chance`` is that share for a cost that knows nothing (the share of the
offsets within ``tau``). Unlike the reconstruction's accuracy it does not depend on PatchMatch's
random search, propagation and filters, and it needs feature maps only, not depth maps
(docs/results.md, "The matching cost at the true surface").
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch

from lumimvs.cli_types import POSITIVE, POSITIVE_INT, check_number
from lumimvs.errors import FormatError, LumimvsError
from lumimvs.mvs.config import MAX_COST, PatchMatchConfig
from lumimvs.mvs.context import PatchContext
from lumimvs.mvs.geometry import select_source_views
from lumimvs.mvs.patchmatch import hypothesis_costs


@dataclass
class CostSweepConfig:
    """Where the cost is swept and what counts as a hit."""

    max_offset: float = 6.0
    """Largest depth offset (mm) from the true plane, each way."""
    offset_step: float = 0.25
    """Step (mm) between the offsets."""
    tau: float = 1.0
    """A pixel is a hit when its lowest-cost offset is at most this far (mm) from zero."""
    stride: int = 6
    """Every ``stride``-th pixel in both directions is swept."""
    view_step: int = 2
    """Every ``view_step``-th view is a reference view."""

    def offsets(self) -> np.ndarray:
        n = int(round(self.max_offset / self.offset_step))
        return np.arange(-n, n + 1) * self.offset_step

    def validate(self) -> None:
        for name in ("max_offset", "offset_step", "tau"):
            check_number("CostSweepConfig", name, getattr(self, name), POSITIVE)
        for name in ("stride", "view_step"):
            check_number("CostSweepConfig", name, getattr(self, name), POSITIVE_INT)
        if self.offset_step > self.max_offset:
            raise LumimvsError(f"CostSweepConfig.offset_step: {self.offset_step} is larger than max_offset {self.max_offset}")


def sweep_view(images: Sequence[torch.Tensor], masks: Sequence[torch.Tensor], K, cams_from_object, ref: int,
               gt_depth: np.ndarray, gt_normal_cam: np.ndarray, pm: PatchMatchConfig, cfg: CostSweepConfig) -> np.ndarray:
    """``(M, P)``: the cost of each of the ``M`` offsets (``cfg.offsets()``) at every swept pixel of view ``ref``.

    ``images``: per view ``(C, H, W)`` feature maps; ``masks``: per view ``(H, W)`` bool;
    ``gt_depth``: ``(H, W)`` camera-z depth of view ``ref`` (0 off the object); ``gt_normal_cam``:
    ``(H, W, 3)`` its normals in the camera frame. Pixels outside the mask or the ground truth are
    not swept. The sources are the reconstruction's (``select_source_views``)."""
    sources = select_source_views(cams_from_object, ref, pm.num_source_views, pm.min_triangulation_angle)
    if not sources:
        raise LumimvsError(f"cost sweep: view {ref} has no source views")
    ctx = PatchContext(list(images), K, cams_from_object, ref, sources, pm, list(masks))
    y, x = swept_pixels(gt_depth, masks[ref].cpu().numpy(), cfg.stride)
    off = cfg.offsets()
    if len(y) == 0:
        return np.zeros((len(off), 0))
    dev, dt = ctx.device, ctx.dtype
    depth = torch.as_tensor(gt_depth[y, x], dtype=dt, device=dev)[None] + torch.as_tensor(off, dtype=dt, device=dev)[:, None]
    normal = torch.as_tensor(gt_normal_cam[y, x], dtype=dt, device=dev)
    normal = normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    normal = normal[None].expand(len(off), -1, -1).contiguous()                                 # (M, P, 3)
    with torch.no_grad():
        costs = hypothesis_costs(ctx, torch.as_tensor(y, device=dev), torch.as_tensor(x, device=dev), depth, normal)
    return costs.cpu().numpy().astype(np.float64)


def swept_pixels(gt_depth: np.ndarray, mask: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """``(y, x)`` of the pixels ``sweep_view`` sweeps, in its column order: every ``stride``-th pixel
    in both directions inside the mask and the ground truth."""
    keep = (np.asarray(gt_depth) > 0) & np.asarray(mask, bool)
    grid = np.zeros_like(keep)
    grid[::stride, ::stride] = True
    return np.nonzero(keep & grid)


def signed_field(costs: np.ndarray, y, x, gt_depth: np.ndarray, gt_normal_cam: np.ndarray, K,
                 cam_from_object, cfg: CostSweepConfig) -> tuple[np.ndarray, np.ndarray]:
    """Where the lowest cost puts each swept pixel's surface: ``(points (P, 3), signed (P,))``.

    ``points`` are the true surface points (object frame) of the pixels with a valid cost at some
    offset; ``signed`` is the lowest-cost offset's displacement along the true outward normal (mm,
    + outside), what ``lumimvs.evaluate.error_field`` measures on a reconstruction. The plane moves
    along the camera axis, so the pixel's point moves by ``offset * ray`` (``ray`` with unit z),
    which is ``offset * (ray . n)`` along the normal ``n``. How well it predicts a reconstruction's
    bias: docs/results.md, "The bias is in the cost at the true plane"."""
    K = np.asarray(K, np.float64)
    T = np.asarray(cam_from_object, np.float64)
    costs = np.asarray(costs, np.float64)
    ok = costs.min(0) < MAX_COST
    y, x = np.asarray(y)[ok], np.asarray(x)[ok]
    best = cfg.offsets()[costs[:, ok].argmin(0)]
    ray = np.stack([(x - K[0, 2]) / K[0, 0], (y - K[1, 2]) / K[1, 1], np.ones(len(x))], 1)
    n = np.asarray(gt_normal_cam, np.float64)[y, x]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    X = np.asarray(gt_depth, np.float64)[y, x, None] * ray
    return (X - T[:3, 3]) @ T[:3, :3], best * np.sum(ray * n, 1)


def summarize(costs: np.ndarray, cfg: CostSweepConfig) -> dict:
    """What the costs ``(M, P)`` of ``sweep_view`` say, as medians over the pixels:

    ``hit_rate`` (share of pixels whose lowest-cost offset is within ``tau``), ``chance`` (the share
    of the offsets within ``tau``), ``median_abs_offset`` (of the lowest-cost offsets),
    ``cost_at_truth`` (the cost at offset 0: high when the features differ between views) and
    ``cost_elsewhere`` (the median cost of the offsets beyond ``tau``: close to ``cost_at_truth``
    when the cost is flat along the ray), ``pixels``."""
    off = cfg.offsets()
    costs = np.asarray(costs, np.float64).reshape(len(off), -1)
    near = np.abs(off) <= cfg.tau + 1e-9
    best = off[costs.argmin(0)] if costs.shape[1] else np.zeros(0)
    nan = float("nan")
    some = costs.shape[1] > 0
    return {"hit_rate": float(np.mean(np.abs(best) <= cfg.tau + 1e-9)) if some else nan,
            "chance": float(near.mean()),
            "median_abs_offset": float(np.median(np.abs(best))) if some else nan,
            "cost_at_truth": float(np.median(costs[len(off) // 2])) if some else nan,
            "cost_elsewhere": float(np.median(np.median(costs[~near], 0))) if some else nan,
            "pixels": int(costs.shape[1])}


def run(rec_dir: str | Path, capture_dir: str | Path, cfg: CostSweepConfig | None = None, device: str = "cpu",
        patchmatch: dict | None = None) -> dict:
    """The sweep of a finished reconstruction (``REC/features``, ``REC/masks``, ``REC/reconstruct.json``)
    of a simulated capture (``gt/views/NN/depth.npy``, ``normal.npy``): ``summarize``'s numbers, the
    hit rate per view, the sweep's settings, and ``signed_field`` over every swept view
    (``field_points (P, 3)``, ``field_signed (P,)``: numpy arrays, not JSON). ``patchmatch``: settings
    that replace the reconstruction's own (``{"mean_sigma": 0}`` sweeps the NCC alone)."""
    from lumimvs.capture.format import load_capture
    from lumimvs.features.maps import load_feature_maps
    from lumimvs.io.provenance import file_sha256
    from lumimvs.mvs.geometry import cams_from_object

    cfg = cfg or CostSweepConfig()
    cfg.validate()
    rec = Path(rec_dir)
    doc_path = rec / "reconstruct.json"
    if not doc_path.is_file():
        raise FormatError(doc_path, None, "no such file (the reconstruction is not finished)")
    doc = json.loads(doc_path.read_text())
    pm_doc = doc.get("patchmatch")
    if not isinstance(pm_doc, dict):
        raise FormatError(doc_path, None, "no 'patchmatch' settings")
    unknown = sorted(set(patchmatch or {}) - {f.name for f in fields(PatchMatchConfig)})
    if unknown:
        raise LumimvsError(f"cost sweep: no PatchMatch setting {', '.join(unknown)}")
    pm = PatchMatchConfig(**{**pm_doc, **(patchmatch or {})})
    if pm.mean_sigma is None:
        raise FormatError(doc_path, None, "'patchmatch.mean_sigma' is not resolved (written by an older lumimvs?)")
    capture = load_capture(capture_dir)
    made = ((doc.get("made_from") or {}).get("capture") or {}).get("capture_json_sha256")
    if made is not None and made != file_sha256(capture.root / "capture.json"):
        raise LumimvsError(f"{rec}: reconstructs another capture than {capture.root} (its capture.json differs)")
    V = capture.num_views
    images, masks = load_feature_maps(rec, V, torch.device(device))
    cams = cams_from_object(capture)
    K = capture.rig.camera.K
    per_view, every, points, signed = {}, [], [], []
    for v in range(0, V, cfg.view_step):
        gt = capture.root / "gt" / "views" / f"{v:02d}"
        for name in ("depth.npy", "normal.npy"):
            if not (gt / name).is_file():
                raise FormatError(gt / name, None, "no such file: the capture has no ground truth (only simulated captures do)")
        depth = np.load(gt / "depth.npy")
        normal = np.load(gt / "normal.npy") @ np.asarray(cams[v])[:3, :3].T  # object -> camera frame
        if depth.shape != tuple(images[v].shape[1:]):
            raise FormatError(gt / "depth.npy", None, f"{depth.shape} for {tuple(images[v].shape[1:])} feature maps")
        costs = sweep_view(images, masks, K, cams, v, depth, normal, pm, cfg)
        per_view[v] = summarize(costs, cfg)["hit_rate"]
        every.append(costs)
        y, x = swept_pixels(depth, masks[v].cpu().numpy(), cfg.stride)
        p, e = signed_field(costs, y, x, depth, normal, K, cams[v], cfg)
        points.append(p)
        signed.append(e)
    out = summarize(np.concatenate(every, axis=1), cfg)
    out.update(per_view={f"{v:02d}": r for v, r in per_view.items()}, rec=str(rec), capture=str(capture.root),
               field_points=np.concatenate(points), field_signed=np.concatenate(signed),
               settings={k: getattr(cfg, k) for k in ("max_offset", "offset_step", "tau", "stride", "view_step")})
    return out
