"""Binary little-endian PLY point clouds (x, y, z, nx, ny, nz, red, green, blue, views).

Written with plain numpy structured arrays. The reader accepts any ``binary_little_endian`` or
``ascii`` PLY whose first element is ``vertex`` with at least ``x, y, z`` (other vertex properties
are returned too; further elements such as faces are skipped when they come after the vertices
of a binary file).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lumimvs.errors import FormatError
from lumimvs.io.files import atomic_path

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_NP_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
              "f4": "float", "f8": "double"}


def point_dtype(extra: dict[str, str] | None = None) -> np.dtype:
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
              ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("views", "<i4")]
    fields += [(k, "<" + v if v[0] not in "<>|" else v) for k, v in (extra or {}).items()]
    return np.dtype(fields)


def write_points_ply(path: str | Path, xyz, normal=None, color=None, views=None,
                     extra: dict[str, np.ndarray] | None = None) -> Path:
    """Write points ``(N, 3)`` with optional normals, uint8 colours, view counts and extra float fields."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    n = len(xyz)
    extra = extra or {}
    arr = np.zeros(n, point_dtype({k: np.asarray(v).dtype.str.lstrip("<>|=") for k, v in extra.items()}))
    arr["x"], arr["y"], arr["z"] = xyz.T
    if normal is not None:
        nn = np.asarray(normal, np.float64).reshape(n, 3)
        arr["nx"], arr["ny"], arr["nz"] = nn.T
    c = np.full((n, 3), 200, np.uint8) if color is None else np.asarray(color).reshape(n, 3)
    if c.dtype != np.uint8:
        c = np.clip(np.round(c), 0, 255).astype(np.uint8)
    arr["red"], arr["green"], arr["blue"] = c.T
    if views is not None:
        arr["views"] = np.asarray(views).reshape(n)
    for k, v in extra.items():
        arr[k] = np.asarray(v).reshape(n)
    header = ["ply", "format binary_little_endian 1.0", "comment written by lumimvs (object frame, mm)",
              f"element vertex {n}"]
    for name in arr.dtype.names:
        header.append(f"property {_NP_TO_PLY[arr.dtype[name].str.lstrip('<>|=')]} {name}")
    header.append("end_header")
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(arr.astype(arr.dtype.newbyteorder("<")).tobytes())
    return path


def read_ply(path: str | Path, require_points: bool = True) -> np.ndarray:
    """Read the ``vertex`` element of a PLY file as a numpy structured array.

    Raises ``FormatError`` naming the file for a missing file, a malformed header, truncated data
    or (with ``require_points``) a file without points.
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, "no such file")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise FormatError(path, None, f"not readable ({e.strerror})") from None
    if not data.startswith(b"ply"):
        raise FormatError(path, None, "not a PLY file (no 'ply' magic)")
    end = data.find(b"end_header")
    if end < 0:
        raise FormatError(path, None, "PLY header has no 'end_header'")
    nl = data.find(b"\n", end)
    if nl < 0:
        raise FormatError(path, "header", "no line break after 'end_header' (truncated file?)")
    body_start = nl + 1
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    fmt, elements = None, []
    for ln, line in enumerate(lines[1:], start=2):
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) < 2:
                raise FormatError(path, "format", f"header line {ln}: 'format' without a format")
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].lstrip("+").isdigit():
                raise FormatError(path, "header", f"line {ln}: expected 'element NAME COUNT' with COUNT >= 0, "
                                  f"got {line.strip()[:60]!r}")
            elements.append([tok[1], int(tok[2]), []])
        elif tok[0] == "property":
            if not elements:
                raise FormatError(path, "header", "property before any element")
            if len(tok) >= 2 and tok[1] == "list":
                if len(tok) != 5:
                    raise FormatError(path, "header", f"line {ln}: expected 'property list COUNT_TYPE TYPE NAME'")
                elements[-1][2].append((tok[-1], "list", tok[2], tok[3]))
            else:
                if len(tok) != 3:
                    raise FormatError(path, "header", f"line {ln}: expected 'property TYPE NAME', got {line.strip()[:60]!r}")
                if tok[1] not in _PLY_TYPES:
                    raise FormatError(path, "header", f"unknown property type {tok[1]!r}")
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
    if fmt not in ("binary_little_endian", "ascii"):
        raise FormatError(path, "format", f"unsupported PLY format {fmt!r} (binary_little_endian or ascii)")
    if not elements or elements[0][0] != "vertex":
        raise FormatError(path, "element vertex", "no vertex element (first element must be 'vertex')")
    _, count, props = elements[0]
    if any(p[1] == "list" for p in props):
        raise FormatError(path, "element vertex", "list properties in vertices are not supported")
    names = [p[0] for p in props]
    if len(set(names)) != len(names):
        raise FormatError(path, "element vertex", "a vertex property is declared twice")
    if not {"x", "y", "z"} <= set(names):
        raise FormatError(path, "element vertex", "vertices need x, y, z properties")
    dtype = np.dtype([(p[0], "<" + p[1]) for p in props])
    if fmt == "binary_little_endian":
        need = count * dtype.itemsize
        if len(data) - body_start < need:
            raise FormatError(path, "element vertex", f"truncated: {count} vertices need {need} bytes, "
                                                      f"file has {len(data) - body_start}")
        arr = np.frombuffer(data, dtype, count=count, offset=body_start).copy()
    else:
        if count > len(data) - body_start:  # every vertex line has at least 2 bytes per property
            raise FormatError(path, "element vertex", f"truncated: expected {count} vertex lines")
        try:
            text = data[body_start:].decode("ascii")
        except UnicodeDecodeError as e:
            raise FormatError(path, "element vertex", f"non-ASCII byte at offset {body_start + e.start} of an ASCII PLY") from None
        rows = text.split("\n")[:count]
        if len(rows) < count:
            raise FormatError(path, "element vertex", f"truncated: expected {count} vertex lines, got {len(rows)}")
        arr = np.zeros(count, dtype)
        vals = np.empty((count, len(names)), np.float64)
        for i, r in enumerate(rows):
            tok = r.split()
            if len(tok) < len(names):
                raise FormatError(path, "element vertex", f"vertex {i} (line {len(lines) + 2 + i}) has {len(tok)} "
                                  f"values, the header declares {len(names)} properties")
            try:
                vals[i] = [float(t) for t in tok[:len(names)]]
            except ValueError:
                raise FormatError(path, "element vertex", f"vertex {i} (line {len(lines) + 2 + i}): not numbers: "
                                  f"{r.strip()[:60]!r}") from None
        with np.errstate(invalid="ignore", over="ignore"):
            for k, nme in enumerate(names):
                col = vals[:, k]
                if dtype[nme].kind in "iu":
                    info = np.iinfo(dtype[nme])
                    if not (np.all(np.isfinite(col)) and col.min(initial=0) >= info.min and col.max(initial=0) <= info.max):
                        raise FormatError(path, f"vertex.{nme}", f"values outside the range of {dtype[nme]}")
                arr[nme] = col
    if require_points and count == 0:
        raise FormatError(path, "element vertex", "the PLY file has no points")
    return arr


def read_points_ply(path: str | Path, require_points: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """``(xyz (N, 3) float64, normals (N, 3) or None)`` of a PLY point cloud."""
    arr = read_ply(path, require_points)
    xyz = np.stack([arr["x"], arr["y"], arr["z"]], -1).astype(np.float64)
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        raise FormatError(path, "vertex.x/y/z", f"{int(bad.sum())} point(s) with NaN or inf coordinates "
                          f"(first: vertex {int(np.argmax(bad))})")
    nrm = None
    if {"nx", "ny", "nz"} <= set(arr.dtype.names):
        nrm = np.stack([arr["nx"], arr["ny"], arr["nz"]], -1).astype(np.float64)
    return xyz, nrm
