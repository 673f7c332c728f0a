"""Property-based fuzz of the loaders (issue 17): mutations of valid documents -- deleted and
renamed keys, wrong types, NaN, huge numbers, truncated or flipped bytes -- may only raise
``LumimvsError`` subclasses. ``fuzz(name, n)`` runs one loader (used by the tests and by
``benchmarks/reliability.py``)."""

from __future__ import annotations

import copy
import json
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lumimvs.errors import LumimvsError

WEIRD = st.sampled_from([None, True, False, 0, -1, 1, 2, 3, 0.5, -0.0, float("nan"), float("inf"), -float("inf"),
                         10**400, -10**400, 1e308, 1e-320, 2**63, "", "x", "rig.json", "../..", [], [1], [[1, 2]],
                         {}, {"a": 1}, [None], ["mm"], "\u00e9\u0000"])


def _paths(doc, prefix=()):
    """Every (path, value) inside a JSON document."""
    yield prefix, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:4]):  # long lists (LED positions): their first entries
            yield from _paths(v, prefix + (i,))


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


@st.composite
def mutated_json(draw, base: dict) -> bytes:
    """``base`` with 1-4 mutations, serialised, possibly with its bytes cut or flipped."""
    doc = json.loads(json.dumps(base))
    for _ in range(draw(st.integers(1, 4))):
        paths = [p for p, _ in _paths(doc) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent, key = _get(doc, path[:-1]), path[-1]
        op = draw(st.sampled_from(["delete", "rename", "set", "scale", "duplicate"]))
        if op == "delete":
            del parent[key]
        elif op == "rename" and isinstance(parent, dict):
            new = draw(st.sampled_from([str(key)[:-1], str(key) + "s", str(key).upper(), "_" + str(key), "x"]))
            parent[new] = parent.pop(key)
        elif op == "scale" and isinstance(parent[key], (int, float)) and not isinstance(parent[key], bool):
            factor = draw(st.sampled_from([-1, 0, 1e300, 1e-300, 10**300, 2.5]))
            try:
                parent[key] = parent[key] * factor
            except OverflowError:  # a huge int times a float
                parent[key] = float("inf")
        elif op == "duplicate" and isinstance(parent, list):
            parent.insert(key, json.loads(json.dumps(parent[key])))
        else:
            parent[key] = copy.deepcopy(draw(WEIRD))  # the pool's lists and dicts must not be mutated
    try:
        data = json.dumps(doc).encode()
    except (ValueError, OverflowError):
        data = b"{}"
    tail = draw(st.sampled_from(["keep", "keep", "keep", "cut", "flip", "utf16"]))
    if tail == "cut":
        data = data[: draw(st.integers(0, max(0, len(data) - 1)))]
    elif tail == "flip" and data:
        i = draw(st.integers(0, len(data) - 1))
        data = data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
    elif tail == "utf16":
        data = data.decode().encode("utf-16")
    return data


# ------------------------------------------------------------------ documents
def _rig_doc() -> dict:
    from lumimvs.rig import get_preset

    return get_preset("lightstage-lite", scale=0.03).to_dict()


def _rig_doc_explicit() -> dict:
    from lumimvs.rig import get_preset

    d = get_preset("lightstage-lite", scale=0.03).to_dict()
    d["leds"] = {"positions": [[0, 0, 357.0], [0, 368.0, 0], [368.0, 0, 0]],
                 "normals": [[0, 0, -1.0], [0, -1.0, 0], [-1.0, 0, 0]], "intensities": [1e4, 2e4, 3e4],
                 "profile": {"type": "table", "angles_deg": [0, 45, 90], "values": [1, 0.7, 0]}}
    d["turntable"] = {"angles": [0.0, 1.0, 2.5]}
    return d


def _capture_doc(rig) -> dict:
    from lumimvs.capture.format import Capture, ImageInfo, PatternSet

    info = ImageInfo(rig.camera.width, rig.camera.height, 3, 16, "linear", "png")
    sets = [PatternSet("model", "linear", ["p0", "n0", "p1"], pos=["p0", "p1"], neg=["n0", None],
                       scale_pos=np.array([1.0, 0.5]), scale_neg=np.array([0.25, 0.0]), meta={"model": "m"}),
            PatternSet("fullon", "fullon", ["fullon"])]
    views = [{"index": v, "theta": float(rig.turntable.angles[v]), "dir": f"views/{v:02d}",
              "mask": f"views/{v:02d}/mask.png"} for v in range(rig.turntable.num_views)]
    cap = Capture(Path("."), rig, info, {"p0": 1.0, "n0": 1.0, "p1": 2.0, "fullon": 1.0}, sets, views,
                  extra={"simulation": {"config": {"seed": 0}}})
    d = cap.to_dict()
    d["rig"] = "rig.json"
    return d


def _ply_bytes(ascii_: bool) -> bytes:
    from lumimvs.io.ply import write_points_ply

    with tempfile.TemporaryDirectory() as t:
        p = write_points_ply(Path(t) / "p.ply", np.arange(15, dtype=float).reshape(5, 3), normal=np.tile([0, 0, 1.0], (5, 1)))
        data = p.read_bytes()
    if not ascii_:
        return data
    return (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            b"property uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
            b"1 2 3 200\n4 5 6 10\n7 8 9 0\n3 0 1 2\n")


@st.composite
def mutated_ply(draw, base: bytes) -> bytes:
    head_end = base.index(b"end_header")
    lines = base[:head_end].split(b"\n")
    op = draw(st.sampled_from(["token", "token", "drop_line", "cut", "flip", "count"]))
    if op in ("token", "count") and len(lines) > 1:
        i = draw(st.integers(1, len(lines) - 1))
        tok = lines[i].split(b" ")
        j = draw(st.integers(0, len(tok) - 1))
        tok[j] = draw(st.sampled_from([b"-1", b"-5", b"0", b"99999999999999", b"nan", b"x", b"", b"list", b"float",
                                       b"double", b"uchar", b"vertex", b"face", b"ascii", b"binary_big_endian"]))
        lines[i] = b" ".join(tok)
        return b"\n".join(lines) + base[head_end:]
    if op == "drop_line" and len(lines) > 1:
        del lines[draw(st.integers(1, len(lines) - 1))]
        return b"\n".join(lines) + base[head_end:]
    if op == "flip":
        i = draw(st.integers(0, len(base) - 1))
        return base[:i] + bytes([base[i] ^ draw(st.integers(1, 255))]) + base[i + 1:]
    return base[: draw(st.integers(0, len(base) - 1))]


# ------------------------------------------------------------------ loaders
def _load_rig(folder: Path, data: bytes):
    from lumimvs.rig import Rig

    (folder / "rig.json").write_bytes(data)
    Rig.load(folder / "rig.json")


def _load_capture(folder: Path, data: bytes):
    from lumimvs.capture.format import load_capture

    (folder / "capture.json").write_bytes(data)
    load_capture(folder)


def _load_ply(folder: Path, data: bytes):
    from lumimvs.io.ply import read_points_ply

    (folder / "p.ply").write_bytes(data)
    read_points_ply(folder / "p.ply")


def _load_model(folder: Path, data: bytes):
    from lumimvs.model.network import load_model

    (folder / "model" / "model.json").write_bytes(data)
    load_model(folder / "model")


def _setup(name: str, folder: Path):
    """Base documents of loader ``name`` and the files the loader needs besides the fuzzed one."""
    import warnings

    from lumimvs.rig import get_preset

    warnings.simplefilter("ignore")  # rig warnings of mutated documents are expected
    if name == "rig":
        return [mutated_json(_rig_doc()), mutated_json(_rig_doc_explicit())], _load_rig
    if name == "capture":
        rig = get_preset("lightstage-lite", scale=0.03, num_views=3)
        rig.save(folder / "rig.json")
        return [mutated_json(_capture_doc(rig))], _load_capture
    if name == "ply":
        return [mutated_ply(_ply_bytes(False)), mutated_ply(_ply_bytes(True))], _load_ply
    if name == "model":
        from lumimvs.model.network import FeatureNet, NetworkConfig, save_model

        net = FeatureNet(NetworkConfig(n_leds=12, sensitive_widths=(8, 8), insensitive_pre_widths=(8, 4),
                                       insensitive_post_widths=(8,), d_sensitive=4, d_insensitive=4))
        save_model(net, folder / "model", {"rig_name": "test"})
        base = json.loads((folder / "model" / "model.json").read_text())
        return [mutated_json(base)], _load_model
    raise ValueError(name)


LOADERS = ("rig", "capture", "ply", "model")


def fuzz(name: str, n: int = 1000) -> dict:
    """Run ``n`` generated documents through loader ``name``. Returns ``{"cases", "lumimvs_errors",
    "accepted", "escapes"}``; ``escapes`` maps each other exception (type and message) to the first
    document that raised it -- what a user would see as a traceback."""
    counts = {"cases": 0, "lumimvs_errors": 0, "accepted": 0, "escapes": {}}
    with tempfile.TemporaryDirectory() as t:
        folder = Path(t)
        strategies, load = _setup(name, folder)

        @settings(max_examples=n, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        @given(data=st.one_of(*strategies))
        def prop(data):
            counts["cases"] += 1
            try:
                load(folder, data)
                counts["accepted"] += 1
            except LumimvsError:
                counts["lumimvs_errors"] += 1
            except Exception as e:  # noqa: BLE001  (collected, reported by the caller)
                key = f"{type(e).__name__}: {str(e).splitlines()[0][:160] if str(e) else ''}"
                counts["escapes"].setdefault(key, data[:400])

        prop()  # derandomized: the same documents every run
    return counts
