"""PLY with an explicit strand element.

groomfit writes binary little-endian PLY::

    element vertex P     float x, y, z [, float width]
    element strand N     int vertex_count [, float root_u, root_v] [, uchar guide]

Vertices are stored strand after strand; ``vertex_count`` says how many
belong to each strand, so strand membership is explicit. A ``comment
groomfit units=<u>`` line records the units. The reader accepts ascii and
binary (either endianness) files with these elements in any order and
ignores other scalar properties and elements. The generic
:func:`write_elements` / :func:`read_elements` also serve point clouds
(e.g. the scalp roots of ``groomfit head --scalp``).
"""

from __future__ import annotations

import re

import numpy as np

from prior.formats.common import (
    UNIT_SCALE,
    FormatError,
    check_finite,
    read_file_bytes,
    write_bytes_atomic,
)
from prior.strands import Curves

EXTENSIONS = (".ply",)

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort",
          "i4": "int", "u4": "uint", "f4": "float", "f8": "double"}  # fmt: skip


def write_elements(
    path, elements: dict[str, dict[str, np.ndarray]], comments: tuple[str, ...] = ()
) -> None:
    """Write binary little-endian PLY; each element is a dict of 1-D columns."""
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {c}" for c in comments]
    body = []
    for name, cols in elements.items():
        lengths = {len(v) for v in cols.values()}
        if len(lengths) != 1:
            raise ValueError(f"element {name}: columns of different lengths")
        header.append(f"element {name} {lengths.pop()}")
        fields = []
        for prop, col in cols.items():
            dt = np.dtype(col.dtype).newbyteorder("<")
            header.append(f"property {_NAMES[dt.str[1:]]} {prop}")
            fields.append((prop, dt))
        rec = np.empty(len(next(iter(cols.values()))), dtype=fields)
        for prop, col in cols.items():
            rec[prop] = col
        body.append(rec.tobytes())
    header.append("end_header")
    write_bytes_atomic(path, [("\n".join(header) + "\n").encode("ascii"), *body])


def read_elements(path) -> tuple[dict[str, np.ndarray], list[str]]:
    """Read a PLY file into ``{element: structured array}`` and its comments."""
    buf = read_file_bytes(path)
    if not buf.startswith(b"ply"):
        raise FormatError(path, "not a PLY file (no 'ply' signature)")
    end = buf.find(b"end_header")
    if end < 0:
        raise FormatError(path, "PLY header has no end_header")
    body_start = buf.index(b"\n", end) + 1
    lines = buf[:end].decode("ascii", errors="replace").splitlines()
    fmt, comments, layout = None, [], []
    for line in lines[1:]:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "comment":
            comments.append(line[len("comment ") :])
        elif words[0] == "element":
            layout.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if not layout:
                raise FormatError(path, "PLY property before any element")
            if words[1] == "list":
                raise FormatError(
                    path,
                    f"list property '{words[-1]}' in element '{layout[-1][0]}' is not supported",
                )
            if words[1] not in _TYPES:
                raise FormatError(path, f"unknown PLY type {words[1]!r}")
            layout[-1][2].append((words[2], _TYPES[words[1]]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FormatError(path, f"unknown PLY format {fmt!r}")
    out: dict[str, np.ndarray] = {}
    if fmt == "ascii":
        rows = buf[body_start:].split()
        pos = 0
        for name, count, props in layout:
            n = count * len(props)
            if pos + n > len(rows):
                raise FormatError(path, f"truncated in element '{name}'")
            vals = np.array(rows[pos : pos + n], dtype=np.float64).reshape(count, len(props))
            rec = np.empty(count, dtype=[(p, t) for p, t in props])
            for j, (p, _) in enumerate(props):
                rec[p] = vals[:, j]
            out[name] = rec
            pos += n
        return out, comments
    order = "<" if fmt == "binary_little_endian" else ">"
    pos = body_start
    for name, count, props in layout:
        dt = np.dtype([(p, order + t) for p, t in props])
        if pos + dt.itemsize * count > len(buf):
            raise FormatError(path, f"truncated in element '{name}' ({count} announced)")
        out[name] = np.frombuffer(buf, dtype=dt, count=count, offset=pos)
        pos += dt.itemsize * count
    return out, comments


def read(path) -> tuple[Curves, float | None]:
    """Curves in file units and the file's metres per unit (None if unknown)."""
    elements, comments = read_elements(path)
    if "vertex" not in elements:
        raise FormatError(path, "PLY has no vertex element")
    if "strand" not in elements:
        raise FormatError(path, "PLY has no strand element (vertex_count per strand)")
    vert, strand = elements["vertex"], elements["strand"]
    for need, rec in (("x", vert), ("y", vert), ("z", vert), ("vertex_count", strand)):
        if need not in rec.dtype.names:
            raise FormatError(path, f"PLY property '{need}' is missing")
    counts = strand["vertex_count"].astype(np.int64)
    if (counts < 1).any():
        raise FormatError(path, "a strand has vertex_count < 1")
    if int(counts.sum()) != len(vert):
        raise FormatError(
            path,
            f"strand vertex counts sum to {int(counts.sum())} but there are {len(vert)} vertices",
        )
    pts = np.stack([vert["x"], vert["y"], vert["z"]], axis=1)
    names = strand.dtype.names
    curves = Curves(
        pts,
        counts,
        widths=vert["width"] if "width" in vert.dtype.names else None,
        root_uv=np.stack([strand["root_u"], strand["root_v"]], 1) if "root_u" in names else None,
        guide=strand["guide"].astype(bool) if "guide" in names else None,
    )
    check_finite(curves, path)
    units = None
    for c in comments:
        m = re.match(r"groomfit units=(\w+)", c)
        if m:
            units = m.group(1)
    return curves, UNIT_SCALE.get(units) if units else None


def write(path, curves: Curves, scale: float, units: str) -> None:
    pts = curves.points.astype(np.float64) / scale
    vertex = {"x": pts[:, 0].astype("f4"), "y": pts[:, 1].astype("f4"), "z": pts[:, 2].astype("f4")}
    if curves.widths is not None:
        vertex["width"] = (curves.widths / scale).astype("f4")
    strand = {"vertex_count": curves.counts.astype("i4")}
    if curves.root_uv is not None:
        strand["root_u"] = curves.root_uv[:, 0].astype("f4")
        strand["root_v"] = curves.root_uv[:, 1].astype("f4")
    if curves.guide is not None:
        strand["guide"] = curves.guide.astype("u1")
    write_elements(
        path, {"vertex": vertex, "strand": strand}, comments=(f"groomfit units={units}",)
    )
