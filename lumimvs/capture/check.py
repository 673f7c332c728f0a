"""``check_capture``: every file of a capture read and checked, all problems collected (each naming
its file) with per-photo saturation counts, instead of stopping at the first.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lumimvs.capture.folder import CAPTURE_JSON, Capture, check_photo_array
from lumimvs.capture.loader import load_capture
from lumimvs.errors import FormatError
from lumimvs.io.images import read_image


@dataclass
class CheckReport:
    """Result of ``check_capture``: every problem found and per-photo saturation counts."""

    root: Path
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # unusual but possible (the rig's warnings)
    saturated: dict[str, int] = field(default_factory=dict)  # "views/NN/photo" -> saturated pixel count
    photos_checked: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems


def check_capture(root: str | Path) -> CheckReport:
    """Read every file of a capture; collect all problems (names each file) instead of stopping at one."""
    import warnings

    root = Path(root)
    with warnings.catch_warnings():  # the rig's warnings go into the report instead
        warnings.simplefilter("ignore")
        cap = load_capture(root)  # structural errors are fatal and raised
    rep = CheckReport(root)
    rep.warnings = cap.rig.check(root / cap.rig_file if cap.rig_file else root / CAPTURE_JSON)
    names = list(cap.photo_scale)
    listed = {cap.view_dir(v).resolve() for v in range(cap.num_views)}
    for parent in sorted({d.parent for d in listed}):
        for d in sorted(parent.iterdir()) if parent.is_dir() and parent != root.resolve() else ():
            if d.is_dir() and not d.name.startswith(".") and d.resolve() not in listed:
                rep.warnings.append(f"{d}: a view folder that capture.json does not list (left by an earlier capture?); "
                                    "it is not read")
    for v in range(cap.num_views):
        vdir = cap.view_dir(v)
        if not vdir.is_dir():
            rep.problems.append(f"{vdir}: missing view folder")
            continue
        expected = {p.name for n in names for p in cap.photo_files(v, n)}
        mpath = cap.mask_path(v)
        if mpath is not None:
            expected.add(mpath.name)
        for f in sorted(p.name for p in vdir.iterdir() if p.is_file() and not p.name.startswith(".")):
            if f not in expected:
                rep.problems.append(f"{vdir / f}: extra file not listed in capture.json")
        for n in names:
            _check_photo(cap, v, n, root, rep)
        if mpath is not None:
            try:
                m = cap.mask(v)
                if not m.any():
                    rep.problems.append(f"{mpath}: empty mask (no object pixel)")
            except FormatError as e:
                rep.problems.append(str(e))
    return rep


def _check_photo(cap: Capture, v: int, name: str, root: Path, rep: CheckReport) -> None:
    """One photo's files into ``rep``: problems, and its saturated pixels (for exposures: the pixels
    saturated in every exposure, the only ones the merge cannot read, under the shortest exposure's file)."""
    clipped, paths, complete = None, cap.photo_files(v, name), True
    for path in paths:
        if not path.is_file():
            rep.problems.append(f"{path}: missing photo")
            complete = False
            continue
        try:
            raw = read_image(path, (cap.image.width, cap.image.height))
            check_photo_array(raw, cap.image, path)
        except FormatError as e:
            rep.problems.append(str(e))
            complete = False
            continue
        rep.photos_checked += 1
        if raw.dtype == np.float32:
            if not np.all(np.isfinite(raw)):
                rep.problems.append(f"{path}: {int(np.sum(~np.isfinite(raw)))} NaN/inf values")
            if np.any(raw < 0):
                rep.problems.append(f"{path}: {int(np.sum(raw < 0))} negative values")
            continue
        at_max = (raw if raw.ndim == 3 else raw[..., None]) == cap.image.max_value
        clipped = at_max if clipped is None else clipped & at_max
    if clipped is not None and complete:
        sat = int(np.sum(np.any(clipped, axis=-1)))
        if sat:
            key = paths[int(np.argmax([s for _, s in cap.exposures[name]]))] if name in cap.exposures else paths[0]
            rep.saturated[str(key.relative_to(root))] = sat
