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
    FormatError,
    checked_curves,
    read_file_bytes,
    units_note,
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
    fmt, comments, layout, body_start = _header(path, buf)
    if fmt == "ascii":
        return _ascii_body(path, buf[body_start:], layout), comments
    order = "<" if fmt == "binary_little_endian" else ">"
    out: dict[str, np.ndarray] = {}
    pos = body_start
    for name, count, props in layout:
        if not props:
            out[name] = np.empty(count, dtype=[])
            continue
        dt = np.dtype([(p, order + t) for p, t in props])
        if pos + dt.itemsize * count > len(buf):
            raise FormatError(path, f"truncated in element '{name}' ({count} announced)")
        out[name] = np.frombuffer(buf, dtype=dt, count=count, offset=pos)
        pos += dt.itemsize * count
    return out, comments


_Layout = list[tuple[str, int, list[tuple[str, str]]]]


def _header(path, buf: bytes) -> tuple[str, list[str], _Layout, int]:
    """The format, comments, ``[(element, count, [(property, dtype)])]`` and
    the offset of the body, or a FormatError naming the bad header line."""
    if not buf.startswith(b"ply"):
        raise FormatError(path, "not a PLY file (no 'ply' signature)")
    fmt, comments, layout = None, [], []
    pos = buf.find(b"\n") + 1
    while True:
        nl = buf.find(b"\n", pos)
        if nl < 0 or pos == 0:
            if buf[pos:].strip() == b"end_header":
                raise FormatError(path, "PLY end_header is not followed by a newline")
            raise FormatError(path, "PLY header has no end_header")
        line = buf[pos:nl].decode("ascii", errors="replace").rstrip("\r")
        pos = nl + 1
        words = line.split()
        if words == ["end_header"]:
            break
        if not words:
            continue
        if words[0] == "format":
            if len(words) < 2:
                raise FormatError(path, "PLY 'format' line names no format")
            fmt = words[1]
        elif words[0] == "comment":
            comments.append(line[len("comment ") :])
        elif words[0] == "element":
            layout.append(_element(path, words, layout))
        elif words[0] == "property":
            _property(path, words, layout)
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FormatError(path, f"unknown PLY format {fmt!r}")
    return fmt, comments, layout, pos


def _element(path, words: list[str], layout: _Layout) -> tuple[str, int, list]:
    if len(words) != 3 or not re.fullmatch(r"[0-9]+", words[2]):
        raise FormatError(path, f"PLY line {' '.join(words)!r}: want 'element NAME COUNT'")
    if any(words[1] == name for name, _, _ in layout):
        raise FormatError(path, f"PLY element '{words[1]}' is declared twice")
    return words[1], int(words[2]), []


def _property(path, words: list[str], layout: _Layout) -> None:
    if not layout:
        raise FormatError(path, "PLY property before any element")
    element, _, props = layout[-1]
    if len(words) > 1 and words[1] == "list":
        raise FormatError(
            path, f"list property '{words[-1]}' in element '{element}' is not supported"
        )
    if len(words) != 3:
        raise FormatError(path, f"PLY line {' '.join(words)!r}: want 'property TYPE NAME'")
    if words[1] not in _TYPES:
        raise FormatError(path, f"unknown PLY type {words[1]!r}")
    if any(words[2] == p for p, _ in props):
        raise FormatError(
            path, f"PLY property '{words[2]}' of element '{element}' is declared twice"
        )
    props.append((words[2], _TYPES[words[1]]))


def _ascii_body(path, body: bytes, layout: _Layout) -> dict[str, np.ndarray]:
    """The elements of an ascii body; integers must be whole and fit their type."""
    rows = body.split()
    out: dict[str, np.ndarray] = {}
    pos = 0
    for name, count, props in layout:
        n = count * len(props)
        if pos + n > len(rows):
            raise FormatError(path, f"truncated in element '{name}'")
        try:
            vals = np.array(rows[pos : pos + n], dtype=np.float64).reshape(count, len(props))
        except ValueError:
            raise FormatError(path, f"a value of element '{name}' is not a number") from None
        rec = np.empty(count, dtype=[(p, t) for p, t in props])
        for j, (p, t) in enumerate(props):
            col = vals[:, j]
            if np.dtype(t).kind in "iu":
                info = np.iinfo(t)
                bad = (col != np.round(col)) | (col < info.min) | (col > info.max)
                if bad.any():
                    raise FormatError(
                        path, f"{name} {p} = {col[bad][0]:g} does not fit a PLY {_NAMES[t]}"
                    )
            rec[p] = col
        out[name] = rec
        pos += n
    return out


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
    names = strand.dtype.names
    if ("root_u" in names) != ("root_v" in names):
        raise FormatError(path, "PLY strand element has only one of root_u and root_v")
    raw = strand["vertex_count"]
    if raw.dtype.kind == "f" and not (np.isfinite(raw) & (raw == np.round(raw))).all():
        raise FormatError(path, "a strand's vertex_count is not a whole number")
    counts = raw.astype(np.int64)
    if (counts < 1).any():
        raise FormatError(path, "a strand has vertex_count < 1")
    if int(counts.sum()) != len(vert):
        raise FormatError(
            path,
            f"strand vertex counts sum to {int(counts.sum())} but there are {len(vert)} vertices",
        )
    curves = checked_curves(
        path,
        np.stack([vert["x"], vert["y"], vert["z"]], axis=1),
        counts,
        widths=vert["width"] if "width" in vert.dtype.names else None,
        root_uv=np.stack([strand["root_u"], strand["root_v"]], 1) if "root_u" in names else None,
        guide=strand["guide"].astype(bool) if "guide" in names else None,
    )
    units = None
    for c in comments:
        m = re.match(r"groomfit units=(\w+)", c)
        if m:
            units = m.group(1)
    return curves, units_note(path, units)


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
