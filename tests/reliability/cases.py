"""The bad-input catalogue of issue 17: every command fed what a careless or hostile user might.

Each ``Case`` is data: the command line (with ``{name}`` placeholders for the fixtures copied into
the case's own folder), an optional ``setup`` that damages those copies, and the words the error
must contain (the file or the option). ``run_case`` runs one in-process through ``lumimvs.cli.main``
and classifies it; ``tests/reliability/test_catalogue.py`` and ``benchmarks/reliability.py`` run the
same list. A case passes when the command exits with 2, names the file or option, prints no
traceback and leaves every file that existed before exactly as it was.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
import traceback
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# ------------------------------------------------------------------ fixtures
FIXTURES = ("run", "cap", "other", "rec", "ev", "dil")


def lumimvs(argv: list[str]) -> tuple[int | None, str, str | None]:
    """Run ``lumimvs argv`` in-process: ``(exit status, stdout + stderr, traceback or None)``."""
    from click.testing import CliRunner

    from lumimvs.cli import main

    tb = None
    rc = None
    with CliRunner().isolation() as (_, _, mixed):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as e:  # noqa: PERF203
            rc = e.code if isinstance(e.code, int) else 1
        except BaseException:  # what main lets through is a traceback for the user
            tb = traceback.format_exc()
        text = mixed.getvalue().decode(errors="replace")
    return rc, text, tb


def build_fixtures(root: Path) -> dict[str, Path]:
    """Small valid inputs, built once: a 5-step lite-rig run (``run``), a 3-view capture photographed
    with its patterns plus full-on and faces (``cap``, float TIFF), another capture of another scene
    (``other``), the full-on features of ``cap`` (``rec``), an evaluation of ``cap``'s ground-truth
    samples (``ev``) and a tiny virtual DiLiGenT-MV root (``dil``)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    fx = {name: root / name for name in FIXTURES}
    small = ["--rig", "lightstage-lite", "--scale", "0.03", "--views", "3", "--file-type", "tiff", "--no-noise"]
    steps = [
        ["train", "--rig", "lightstage-lite", "--out", fx["run"], "--steps", "5", "--eval-batches", "2",
         "--checkpoint-every", "2", "--quiet"],
        ["simulate", *small, "--model", fx["run"], "--patterns", "model,fullon,faces", "--out", fx["cap"]],
        ["simulate", *small, "--scene", "painted-egg", "--patterns", "fullon,faces", "--out", fx["other"]],
        ["features", fx["cap"], "--method", "fullon", "--out", fx["rec"]],
        ["evaluate", fx["cap"] / "gt" / "samples.ply", "--gt", fx["cap"], "--out", fx["ev"]],
        ["diligent", "synth", "--out", fx["dil"], "--object", "egg", "--scene", "painted-egg", "--size", "32", "27",
         "--views", "3", "--no-noise", "--quiet"],
    ]
    for argv in steps:
        if Path(argv[argv.index("--out") + 1]).exists():
            continue
        rc, text, tb = lumimvs(argv)
        if rc != 0 or tb:
            raise RuntimeError(f"fixture {' '.join(map(str, argv))} failed ({rc}):\n{text}\n{tb or ''}")
    return fx


# ------------------------------------------------------------------ damage
def edit_json(path: Path, fn: Callable[[dict], None]) -> None:
    d = json.loads(Path(path).read_text())
    fn(d)
    Path(path).write_text(json.dumps(d))


def png_with_header(path: Path, width: int, height: int) -> None:
    """A PNG whose IHDR claims ``width x height`` 16-bit RGB pixels (and holds almost none)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", width, height, 16, 2, 0, 0, 0)
    Path(path).write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
                           + chunk(b"IEND", b""))


def truncate(path: Path, keep: float = 0.5) -> None:
    data = Path(path).read_bytes()
    Path(path).write_bytes(data[: int(len(data) * keep)])


def tiff_with_nan(path: Path) -> None:
    from lumimvs.io.images import read_image, write_image

    img = read_image(path).copy()
    img[img.shape[0] // 2, img.shape[1] // 2] = np.nan
    write_image(path, img)


def _rig_doc(W: Path, fn: Callable[[dict], None] | None = None, name: str = "rig.json") -> Path:
    from lumimvs.rig import get_preset

    d = get_preset("lightstage-lite", scale=0.03).to_dict()
    if fn:
        fn(d)
    p = W / name
    p.write_text(json.dumps(d))
    return p


def _set(d, path, value):
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value


# ------------------------------------------------------------------ cases
@dataclass
class Case:
    """One bad input: ``argv`` (``{fixture}`` and ``{W}``, the case's folder, are filled in), the
    fixtures copied into ``W`` first, ``setup(W)`` to damage them, and the words the message names."""

    id: str
    cls: str
    argv: list[str]
    names: list[str]
    needs: tuple[str, ...] = ()
    setup: Callable[[Path], None] | None = None
    owner: str = ""
    """Whose fix the case waits on where it fails (for the report; nothing is marked xfail)."""


@dataclass
class Outcome:
    case: Case
    rc: int | None
    text: str
    traceback: str | None
    changed: list[str] = field(default_factory=list)
    added: list[str] = field(default_factory=list)

    @property
    def kind(self) -> str:
        """``clear`` | ``traceback`` | ``silent`` (exit 0) | ``unclear`` (non-zero, but not 2 or not naming it)."""
        if self.traceback or "Traceback (most recent call last)" in self.text:
            return "traceback"
        if self.rc == 0:
            return "silent"
        if self.rc != 2 or not all(n in self.text for n in self.case.names):
            return "unclear"
        return "clear"

    @property
    def ok(self) -> bool:
        return self.kind == "clear" and not self.changed


def _hashes(root: Path) -> dict[str, str]:
    out = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            try:
                out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
            except OSError:
                out[str(p.relative_to(root))] = "unreadable"
    return out


def run_case(case: Case, fixtures: dict[str, Path], work: Path) -> Outcome:
    """Copy the fixtures the case needs into ``work``, damage them, run the command, compare hashes."""
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    for name in case.needs:
        dst = work / name
        if not dst.exists():
            shutil.copytree(fixtures[name], dst)
    if case.setup:
        case.setup(work)
    before = _hashes(work)
    fill = {"W": str(work), **{n: str(work / n) for n in case.needs}}
    argv = [a.format(**fill) for a in case.argv]
    rc, text, tb = lumimvs(argv)
    after = _hashes(work)
    changed = sorted(k for k, h in before.items() if after.get(k) != h)
    added = sorted(k for k in after if k not in before)
    return Outcome(case, rc, text, tb, changed, added)


def _c(id, cls, argv, names, needs=(), setup=None, owner=""):
    return Case(id, cls, argv.split() if isinstance(argv, str) else argv, names, tuple(needs), setup, owner)


def _capture_json(fn):
    return lambda W: edit_json(W / "cap" / "capture.json", fn)


def _linear(d):
    return next(s for s in d["pattern_sets"] if s["kind"] == "linear")


def _other_rig(W):
    _rig_doc(W, lambda d: d["leds"].__setitem__("intensity", d["leds"]["intensity"] * 2), "other_rig.json")


CASES: list[Case] = [
    # ---------------------------------------------------------------- rig show / export / plot
    _c("rig-show-misspelt-key", "malformed rig.json", "rig show {W}/rig.json", ["rig.json", "radiometric_scal", "did you mean"],
       setup=lambda W: _rig_doc(W, lambda d: d.__setitem__("radiometric_scal", d.pop("radiometric_scale")))),
    _c("rig-show-misspelt-nested-key", "malformed rig.json", "rig show {W}/rig.json", ["rig.json", "leds.box.pitsch"],
       setup=lambda W: _rig_doc(W, lambda d: d["leds"]["box"].__setitem__("pitsch", d["leds"]["box"].pop("pitch")))),
    _c("rig-show-not-utf8", "malformed rig.json", "rig show {W}/rig.json", ["rig.json", "UTF-8"],
       setup=lambda W: (W / "rig.json").write_bytes(b'{"format": "lumimvs.rig", "name": "caf\xe9"}')),
    _c("rig-show-truncated-json", "malformed rig.json", "rig show {W}/rig.json", ["rig.json", "JSON"],
       setup=lambda W: truncate(_rig_doc(W), 0.6)),
    _c("rig-show-leds-facing-out", "rig physics", "rig show {W}/rig.json", ["rig.json", "leds.normals"],
       setup=lambda W: _rig_doc(W, lambda d: d.__setitem__("leds", {
           "positions": [[0, 0, 300.0], [0, 0, -300.0]], "normals": [[0, 0, 1.0], [0, 0, -1.0]], "intensity": 1.0}))),
    _c("rig-show-all-leds-dark", "rig physics", "rig show {W}/rig.json", ["rig.json", "leds.intensity"],
       setup=lambda W: _rig_doc(W, lambda d: d["leds"].__setitem__("intensity", 0.0))),
    _c("rig-show-camera-turned-away", "rig physics", "rig show {W}/rig.json", ["rig.json", "camera", "working volume"],
       setup=lambda W: _rig_doc(W, lambda d: d["camera"].__setitem__("cam_from_world", {
           "R": (np.diag([-1.0, 1, -1]) @ np.asarray(d["camera"]["cam_from_world"]["R"])).tolist(),
           "t": (np.diag([-1.0, 1, -1]) @ np.asarray(d["camera"]["cam_from_world"]["t"])).tolist()}))),
    _c("rig-show-duplicate-angles", "rig physics", "rig show {W}/rig.json", ["rig.json", "turntable.angles"],
       setup=lambda W: _rig_doc(W, lambda d: d.__setitem__("turntable", {"angles": [0.0, 1.0, 1.0]}))),
    _c("rig-show-billion-views", "rig physics", "rig show {W}/rig.json", ["rig.json", "turntable.num_views"],
       setup=lambda W: _rig_doc(W, lambda d: d.__setitem__("turntable", {"num_views": 10**9}))),
    _c("rig-show-huge-number", "rig physics", "rig show {W}/rig.json", ["rig.json", "camera.K"],
       setup=lambda W: _huge_focal_length(W)),
    _c("rig-show-folder", "malformed rig.json", "rig show {W}", ["is a folder"]),
    _c("rig-show-scale-0", "numeric option", "rig show lightstage-lite --scale 0", ["--scale"]),
    _c("rig-show-scale-nan", "numeric option", "rig show lightstage-lite --scale nan", ["--scale"]),
    _c("rig-export-scale-negative", "numeric option", "rig export lightstage-lite --scale -1 --out {W}/r.json", ["--scale"]),
    _c("rig-export-existing-file", "output path", "rig export lightstage-lite --out {W}/rig.json", ["rig.json", "--overwrite"],
       setup=lambda W: (W / "rig.json").write_text("mine")),
    _c("rig-export-parent-is-file", "output path", "rig export lightstage-lite --out {W}/afile/rig.json", ["afile"],
       setup=lambda W: (W / "afile").write_text("x"), owner="H3 (io/files.py, cli.py)"),
    _c("rig-plot-parent-is-file", "output path", "rig plot lightstage-lite --out {W}/afile/rig.png", ["afile"],
       setup=lambda W: (W / "afile").write_text("x"), owner="H3 (io/files.py, cli.py)"),
    _c("rig-plot-unwritable", "output path", "rig plot lightstage-lite --out /proc/lumimvs-rig.png", ["/proc/lumimvs-rig.png"],
       owner="H3 (io/files.py, cli.py)"),
    # ---------------------------------------------------------------- simulate
    _c("simulate-views-0", "numeric option", "simulate --rig lightstage-lite --scale 0.03 --views 0 --out {W}/c", ["--views"]),
    _c("simulate-views-1", "numeric option", "simulate --rig lightstage-lite --scale 0.03 --views 1 --out {W}/c", ["--views"],
       owner="H3 (numeric options)"),
    _c("simulate-views-billion", "numeric option", "simulate --rig lightstage-lite --scale 0.03 --views 1000000000 --out {W}/c",
       ["--views"]),
    _c("simulate-scale-0", "numeric option", "simulate --rig lightstage-lite --scale 0 --views 2 --out {W}/c", ["--scale"]),
    _c("simulate-scale-nan", "numeric option", "simulate --rig lightstage-lite --scale nan --views 2 --out {W}/c", ["--scale"]),
    _c("simulate-supersample-0", "numeric option", "simulate --rig lightstage-lite --scale 0.03 --views 2 --supersample 0 "
       "--out {W}/c", ["supersample"]),
    _c("simulate-other-settings", "overwrite rule", "simulate --rig lightstage-lite --scale 0.03 --views 3 --file-type tiff "
       "--no-noise --model {run} --patterns model,fullon,faces --seed 7 --out {cap}", ["capture.json", "--overwrite"],
       needs=("cap", "run"), owner="H3 (simulate overwrite)"),
    _c("simulate-out-is-file", "output path", "simulate --rig lightstage-lite --scale 0.03 --views 2 --out {W}/afile",
       ["afile"], setup=lambda W: (W / "afile").write_text("x"), owner="H3 (output paths)"),
    _c("simulate-unknown-scene", "malformed input", "simulate --rig lightstage-lite --scale 0.03 --views 2 --scene "
       "{W}/nope.json --out {W}/c", ["nope.json"]),
    _c("simulate-bad-rig", "malformed rig.json", "simulate --rig {W}/rig.json --scale 0.03 --views 2 --out {W}/c",
       ["rig.json", "workingvolume"],
       setup=lambda W: _rig_doc(W, lambda d: d.__setitem__("workingvolume", d.pop("working_volume")))),
    _c("simulate-nan-pattern-file", "NaN input", "simulate --rig lightstage-lite --scale 0.03 --views 2 --patterns matrix "
       "--pattern-file {W}/W.npy --out {W}/c", ["W.npy"],
       setup=lambda W: np.save(W / "W.npy", np.full((2, 1536), np.nan)), owner="renderer engineer (capture/simulate.py) / model/patterns.py"),
    # ---------------------------------------------------------------- capture check
    _c("check-misspelt-key", "malformed capture.json", "capture check {cap}", ["capture.json", "pattern_set", "did you mean"],
       needs=("cap",), setup=_capture_json(lambda d: d.__setitem__("pattern_set", d.pop("pattern_sets")))),
    _c("check-theta-nan", "malformed capture.json", "capture check {cap}", ["capture.json", "views[1].theta"],
       needs=("cap",), setup=lambda W: (W / "cap/capture.json").write_text(
           json.dumps(json.loads((W / "cap/capture.json").read_text())).replace('"theta": 2.0943951023931953', '"theta": NaN'))),
    _c("check-view-twice", "malformed capture.json", "capture check {cap}", ["capture.json", "listed twice"],
       needs=("cap",), setup=_capture_json(lambda d: d["views"].append(dict(d["views"][0])))),
    _c("check-fullon-two-photos", "malformed capture.json", "capture check {cap}", ["capture.json", "fullon"],
       needs=("cap",), setup=_capture_json(lambda d: [s["photos"].append("face_+x") for s in d["pattern_sets"]
                                                     if s["kind"] == "fullon"])),
    _c("check-scale-neg-negative", "malformed capture.json", "capture check {cap}", ["capture.json", "scale_neg"],
       needs=("cap",), setup=_capture_json(lambda d: _linear(d)["scale_neg"].__setitem__(0, -0.5))),
    _c("check-scale-pos-nan", "malformed capture.json", "capture check {cap}", ["capture.json", "scale_pos"],
       needs=("cap",), setup=lambda W: (W / "cap/capture.json").write_text(_nan_scale_pos(W))),
    _c("check-view-dir-escapes", "hostile input", "capture check {cap}", ["capture.json", "views[0].dir"],
       needs=("cap",), setup=_capture_json(lambda d: d["views"][0].__setitem__("dir", "../../../etc"))),
    _c("check-not-a-capture", "malformed capture.json", "capture check {W}", ["capture.json"]),
    _c("check-truncated-json", "malformed capture.json", "capture check {cap}", ["capture.json", "JSON"],
       needs=("cap",), setup=lambda W: truncate(W / "cap/capture.json", 0.5)),
    _c("check-forged-png-header", "malformed PNG", "capture check {cap}", ["mask.png", "100000x100000"],
       needs=("cap",), setup=lambda W: png_with_header(W / "cap/views/01/mask.png", 100000, 100000)),
    _c("check-nan-photo", "NaN photo", "capture check {cap}", ["fullon.tif", "NaN"],
       needs=("cap",), setup=lambda W: tiff_with_nan(W / "cap/views/00/fullon.tif")),
    _c("check-rig-mismatch", "malformed capture.json", "capture check {cap}", ["capture.json", "rig mismatch"],
       needs=("cap",), setup=_capture_json(lambda d: d["image"].__setitem__("width", 64))),
    # ---------------------------------------------------------------- patterns / evaluate-model / train
    _c("patterns-out-is-file", "output path", "patterns --model {run} --out {W}/afile", ["afile"], needs=("run",),
       setup=lambda W: (W / "afile").write_text("x"), owner="training engineer (train/commands.py, model/patterns.py)"),
    _c("patterns-model-json-not-json", "malformed model card", "patterns --model {run} --out {W}/p", ["model.json"],
       needs=("run",), setup=lambda W: truncate(W / "run/model/model.json", 0.5)),
    _c("patterns-other-rig", "foreign input", "patterns --model {run} --rig {W}/other_rig.json --out {W}/p", ["fingerprint"],
       needs=("run",), setup=_other_rig),
    _c("evaluate-model-missing", "malformed model card", "evaluate-model --model {W}/nomodel", ["nomodel"]),
    _c("evaluate-model-card-missing-field", "malformed model card", "evaluate-model --model {run} --batches 2",
       ["model.json", "config"], needs=("run",), setup=lambda W: edit_json(W / "run/model/model.json", lambda d: d.pop("config"))),
    _c("evaluate-model-truncated-weights", "malformed model card", "evaluate-model --model {run} --batches 2", ["model.pt"],
       needs=("run",), setup=lambda W: truncate(W / "run/model/model.pt", 0.5)),
    _c("train-resume-without-last-pt", "rerun", "train --out {run} --resume --quiet", ["last.pt"], needs=("run",),
       setup=lambda W: (W / "run/checkpoints/last.pt").unlink(), owner="training engineer"),
    _c("train-resume-truncated-last-pt", "rerun", "train --out {run} --resume --quiet", ["last.pt"], needs=("run",),
       setup=lambda W: truncate(W / "run/checkpoints/last.pt", 0.5)),
    _c("train-existing-run", "overwrite rule", "train --rig lightstage-lite --out {run} --steps 5 --quiet", ["--overwrite"],
       needs=("run",)),
    _c("train-bad-rig", "malformed rig.json", "train --rig {W}/rig.json --out {W}/r --steps 5 --quiet", ["rig.json", "intensty"],
       setup=lambda W: _rig_doc(W, lambda d: d["leds"].__setitem__("intensty", d["leds"].pop("intensity")))),
    _c("train-lr-nan", "numeric option", "train --rig lightstage-lite --out {W}/r --steps 5 --lr nan --quiet", ["lr", "nan"],
       owner="training engineer"),
    _c("train-steps-0", "numeric option", "train --rig lightstage-lite --out {W}/r --steps 0 --quiet", ["--steps"]),
    # ---------------------------------------------------------------- features
    _c("features-pca-0", "numeric option", "features {cap} --method fullon --pca 0 --out {W}/r", ["--pca"], needs=("cap",)),
    _c("features-batch-0", "numeric option", "features {cap} --method fullon --batch 0 --out {W}/r", ["--batch"], needs=("cap",)),
    _c("features-batch-negative", "numeric option", "features {cap} --method fullon --batch -5 --out {W}/r", ["--batch"],
       needs=("cap",)),
    _c("features-foreign-folder", "stale output", "features {other} --method fullon --out {rec}", ["rec"],
       needs=("other", "rec"), owner="H3 (stale outputs)"),
    _c("features-truncated-npy-rerun", "rerun", "features {cap} --method fullon --out {rec}", ["00.npy"],
       needs=("cap", "rec"), setup=lambda W: truncate(W / "rec/features/00.npy", 0.5), owner="H3 (stale outputs)"),
    _c("features-nan-photo", "NaN photo", "features {cap} --method fullon --out {W}/r", ["fullon.tif"],
       needs=("cap",), setup=lambda W: tiff_with_nan(W / "cap/views/01/fullon.tif"), owner="H3 (NaN features)"),
    _c("features-nan-model-photo", "NaN photo", "features {cap} --model {run} --out {W}/r", ["pattern_03_pos.tif"],
       needs=("cap", "run"), setup=lambda W: tiff_with_nan(W / "cap/views/00/pattern_03_pos.tif"), owner="H3 (NaN features)"),
    _c("features-swapped-weights", "foreign input", "features {cap} --model {W}/m2 --out {W}/r", ["model.pt"],
       needs=("cap", "run"), setup=lambda W: _swap_weights(W), owner="H3 (weights checksum)"),
    _c("features-out-parent-is-file", "output path", "features {cap} --method fullon --out {W}/afile/r", ["afile"],
       needs=("cap",), setup=lambda W: (W / "afile").write_text("x"), owner="H3 (output paths)"),
    _c("features-out-is-file", "output path", "features {cap} --method fullon --out {W}/afile", ["afile"],
       needs=("cap",), setup=lambda W: (W / "afile").write_text("x"), owner="H3 (output paths)"),
    _c("features-missing-model", "malformed model card", "features {cap} --model {W}/nomodel --out {W}/r", ["nomodel"],
       needs=("cap",)),
    _c("features-forged-mask", "malformed PNG", "features {cap} --method fullon --out {W}/r", ["mask.png"],
       needs=("cap",), setup=lambda W: png_with_header(W / "cap/views/02/mask.png", 100000, 100000)),
    # ---------------------------------------------------------------- reconstruct
    _c("reconstruct-foreign-folder", "stale output", "reconstruct {other} --method fullon --out {rec} --iterations 1",
       ["rec"], needs=("other", "rec"), owner="H3 (stale outputs)"),
    _c("reconstruct-truncated-features", "rerun", "reconstruct {cap} --method fullon --out {rec} --iterations 1",
       ["00.npy"], needs=("cap", "rec"), setup=lambda W: truncate(W / "rec/features/00.npy", 0.5),
       owner="H3 (datasets/reconstruct.py, pipeline.py)"),
    _c("reconstruct-cost-truncation-nan", "numeric option", "reconstruct {cap} --method fullon --out {W}/r --cost-truncation nan",
       ["--cost-truncation"], needs=("cap",), owner="H3 (numeric options)"),
    _c("reconstruct-mean-sigma-negative", "numeric option", "reconstruct {cap} --method fullon --out {W}/r --mean-sigma -1",
       ["--mean-sigma"], needs=("cap",), owner="H3 (numeric options)"),
    _c("reconstruct-mean-sigma-inf", "numeric option", "reconstruct {cap} --method fullon --out {W}/r --mean-sigma inf",
       ["--mean-sigma"], needs=("cap",), owner="H3 (numeric options)"),
    _c("reconstruct-out-parent-is-file", "output path", "reconstruct {cap} --method fullon --out {W}/afile/r",
       ["afile"], needs=("cap",), setup=lambda W: (W / "afile").write_text("x"), owner="H3 (output paths)"),
    _c("reconstruct-theta-nan", "malformed capture.json", "reconstruct {cap} --method fullon --out {W}/r",
       ["capture.json", "theta"], needs=("cap",), setup=lambda W: (W / "cap/capture.json").write_text(
           (W / "cap/capture.json").read_text().replace('"theta": 0.0', '"theta": NaN', 1))),
    # ---------------------------------------------------------------- evaluate
    _c("evaluate-rewrites-metrics", "overwrite rule", "evaluate {cap}/gt/samples.ply --gt {cap} --out {ev} --tau 2",
       ["metrics.json", "--overwrite"], needs=("cap", "ev"), owner="H3 (overwrite rules)"),
    _c("evaluate-tau-nan", "numeric option", "evaluate {cap}/gt/samples.ply --gt {cap} --out {W}/e --tau nan", ["--tau"],
       needs=("cap",), owner="H3 (numeric options)"),
    _c("evaluate-tau-0", "numeric option", "evaluate {cap}/gt/samples.ply --gt {cap} --out {W}/e --tau 0", ["--tau"],
       needs=("cap",)),
    _c("evaluate-negative-vertex-count", "malformed PLY", "evaluate {W}/p.ply --gt {cap} --out {W}/e", ["p.ply", "COUNT"],
       needs=("cap",), setup=lambda W: (W / "p.ply").write_bytes(
           b"ply\nformat binary_little_endian 1.0\nelement vertex -3\nproperty float x\nproperty float y\n"
           b"property float z\nend_header\n" + b"\0" * 36)),
    _c("evaluate-ascii-short-rows", "malformed PLY", "evaluate {W}/p.ply --gt {cap} --out {W}/e", ["p.ply", "vertex 1"],
       needs=("cap",), setup=lambda W: (W / "p.ply").write_bytes(
           b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
           b"1 2 3\n4 5\n")),
    _c("evaluate-nan-points", "malformed PLY", "evaluate {W}/p.ply --gt {cap} --out {W}/e", ["p.ply", "NaN"],
       needs=("cap",), setup=lambda W: (W / "p.ply").write_bytes(
           b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
           b"1 2 3\nnan 5 6\n")),
    _c("evaluate-empty-ply", "malformed PLY", "evaluate {W}/p.ply --gt {cap} --out {W}/e", ["p.ply", "no points"],
       needs=("cap",), setup=lambda W: (W / "p.ply").write_bytes(
           b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n")),
    _c("evaluate-not-ply", "malformed PLY", "evaluate {W}/p.ply --gt {cap} --out {W}/e", ["p.ply"],
       needs=("cap",), setup=lambda W: (W / "p.ply").write_bytes(b"\x89PNG not a point cloud")),
    _c("evaluate-gt-without-gt", "malformed input", "evaluate {cap}/gt/samples.ply --gt {W}/nogt --out {W}/e", ["nogt"],
       needs=("cap",), setup=lambda W: (W / "nogt").mkdir()),
    # ---------------------------------------------------------------- demo
    _c("demo-scale-0", "numeric option", "demo --out {W}/d --scale 0", ["--scale"]),
    _c("demo-scale-nan", "numeric option", "demo --out {W}/d --scale nan", ["--scale"]),
    _c("demo-views-1", "numeric option", "demo --out {W}/d --views 1", ["--views"]),
    _c("demo-unknown-scene", "malformed input", "demo --out {W}/d --scene no-such-scene --scale 0.03", ["no-such-scene"]),
    _c("demo-out-is-file", "output path", "demo --out {W}/afile --scale 0.03 --views 2", ["afile"],
       setup=lambda W: (W / "afile").write_text("x"), owner="H3 (output paths)"),
    # ---------------------------------------------------------------- diligent
    _c("diligent-show-missing-root", "malformed input", "diligent show --root {W}/nodata --object egg", ["nodata"]),
    _c("diligent-show-identical-poses", "malformed input", "diligent show --root {dil} --object egg", ["Calib_Results.mat", "Rc_2"],
       needs=("dil",), setup=lambda W: _copy_pose(W)),
    _c("diligent-show-short-light-file", "malformed input", "diligent show --root {dil} --object egg", ["light_directions.txt"],
       needs=("dil",), setup=lambda W: _drop_last_line(W / "dil/mvpmsData/eggPNG/view_02/light_directions.txt")),
    _c("diligent-show-forged-photo", "malformed PNG", "diligent show --root {dil} --object egg", ["005.png"],
       needs=("dil",), setup=lambda W: png_with_header(W / "dil/mvpmsData/eggPNG/view_01/005.png", 100000, 100000)),
    _c("diligent-reconstruct-pca-0", "numeric option", "diligent reconstruct --root {dil} --object egg --method mean-photo "
       "--pca 0 --out {W}/r", ["--pca"], needs=("dil",)),
    _c("diligent-evaluate-missing-points", "malformed input", "diligent evaluate --root {dil} --object egg --points {W}/nope",
       ["nope"], needs=("dil",)),
]


def _huge_focal_length(W: Path) -> None:
    """fx written as a 400-digit integer: valid JSON, not a float64."""
    p = _rig_doc(W)
    d = json.loads(p.read_text())
    fx = d["camera"]["K"][0][0]
    d["camera"]["K"][0][0] = "FX"
    p.write_text(json.dumps(d).replace('"FX"', "1" + "0" * 400))
    assert fx > 0


def _nan_scale_pos(W: Path) -> str:
    d = json.loads((W / "cap/capture.json").read_text())
    _linear(d)["scale_pos"][2] = float("nan")
    return json.dumps(d)  # json writes NaN, as a careless script would


def _swap_weights(W: Path) -> None:
    """A model folder whose model.pt is another model's weights (the card's checksum no longer matches)."""
    import torch

    shutil.copytree(W / "run/model", W / "m2")
    sd = torch.load(W / "m2/model.pt", map_location="cpu", weights_only=True)
    sd = {k: (v + 0.01 if v.is_floating_point() else v) for k, v in sd.items()}
    torch.save(sd, W / "m2/model.pt")


def _copy_pose(W: Path) -> None:
    import scipy.io

    calib = W / "dil/mvpmsData/eggPNG/Calib_Results.mat"
    mat = {k: v for k, v in scipy.io.loadmat(str(calib)).items() if not k.startswith("__")}
    mat["Rc_2"], mat["Tc_2"] = mat["Rc_1"], mat["Tc_1"]
    scipy.io.savemat(str(calib), mat)


def _drop_last_line(path: Path) -> None:
    lines = Path(path).read_text().splitlines()
    Path(path).write_text("\n".join(lines[:-1]) + "\n")


def summary(outcomes: list[Outcome]) -> dict:
    return {
        "cases": len(outcomes),
        "clear_errors": sum(o.kind == "clear" for o in outcomes),
        "tracebacks": sum(o.kind == "traceback" for o in outcomes),
        "silent": sum(o.kind == "silent" for o in outcomes),
        "files_changed": sum(bool(o.changed) for o in outcomes),
    }


def describe(o: Outcome) -> str:
    """One paragraph on a failing outcome, for test messages and the benchmark's list."""
    last = (o.traceback or o.text).strip().splitlines()[-3:]
    why = {"silent": "exit 0 (accepted)", "traceback": "traceback", "unclear": f"exit {o.rc}, should be 2 and name "
           f"{o.case.names}", "clear": "clear error"}[o.kind]
    ch = f"; changed {o.changed}" if o.changed else ""
    return f"{o.case.id} [{o.case.cls}]: {why}{ch}\n    " + "\n    ".join(last)

