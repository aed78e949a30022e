"""USC-HairSalon ``.data``: int32 strand count, then per strand an int32 vertex
count n and n x 3 float32 positions (little-endian). No units are stored;
HairSalon-style files are usually centimetres or metres (guessed from size).
Strands with zero vertices (empty roots) are skipped on read.
"""

from __future__ import annotations

import struct

import numpy as np

from prior.formats.common import FormatError, checked_curves, read_file_bytes, write_bytes_atomic
from prior.strands import Curves

EXTENSIONS = (".data",)


def read(path) -> tuple[Curves, float | None]:
    """Curves in file units and the file's metres per unit (None if unknown)."""
    buf = read_file_bytes(path)
    if len(buf) < 4:
        raise FormatError(path, f"truncated: {len(buf)} bytes, no strand count")
    (num,) = struct.unpack_from("<i", buf, 0)
    if num < 0:
        raise FormatError(path, f"negative strand count {num}")
    if num > (len(buf) - 4) // 4:
        raise FormatError(path, f"header says {num} strands but the file has {len(buf)} bytes")
    uniform = _uniform(buf, num)
    if uniform is not None:  # every strand has the same count: one strided copy
        counts = np.full(num, uniform, np.int64)
        rows = np.frombuffer(buf, dtype="<f4", offset=4).reshape(num, 1 + 3 * uniform)
        points = np.ascontiguousarray(rows[:, 1:]).reshape(-1, 3)
        return checked_curves(path, points, counts[counts > 0]), None
    counts, starts = _layout(path, buf, num)
    floats = np.frombuffer(buf, dtype="<f4")
    # Vertex data sits between the int32 counts: gather the float runs, a block
    # of strands at a time (the index arrays would otherwise be 5x the file).
    keep = counts > 0
    counts, starts = counts[keep], starts[keep]
    points = np.empty((int(counts.sum()), 3), dtype="<f4")
    ends = np.cumsum(counts)
    marks = np.arange(0, int(ends[-1]) if len(ends) else 0, _BLOCK)
    block = np.unique(np.searchsorted(ends, marks, side="right"))  # first strand of each
    for a, b in zip(block, [*block[1:], len(counts)][: len(block)], strict=True):
        run = 3 * counts[a:b]
        first = np.cumsum(run) - run
        index = np.repeat(starts[a:b] // 4 - first, run) + np.arange(int(run.sum()))
        lo = int(ends[a] - counts[a])
        points[lo : int(ends[b - 1])] = floats[index].reshape(-1, 3)
    return checked_curves(path, points, counts), None


_BLOCK = 1 << 20
"""Vertices gathered at a time by :func:`read` (bounds its index arrays)."""


def _uniform(buf: bytes, num: int) -> int | None:
    """The vertex count every strand of ``buf`` has, when they all have the same
    one and the file holds exactly those strands; else None."""
    if num == 0 or len(buf) < 8:
        return None
    (n,) = struct.unpack_from("<i", buf, 4)
    if n < 0 or len(buf) != 4 + num * (4 + 12 * n):
        return None
    heads = np.frombuffer(buf, dtype="<i4", offset=4).reshape(num, 1 + 3 * n)[:, 0]
    return n if (heads == n).all() else None


def _layout(path, buf: bytes, num: int) -> tuple[np.ndarray, np.ndarray]:
    """Each strand's vertex count and the byte offset of its first vertex, checked."""
    counts = np.empty(num, dtype=np.int64)
    starts = np.empty(num, dtype=np.int64)
    pos = 4
    for i in range(num):
        if pos + 4 > len(buf):
            raise FormatError(path, f"truncated at strand {i} of {num} (no vertex count)")
        (n,) = struct.unpack_from("<i", buf, pos)
        if n < 0:
            raise FormatError(path, f"strand {i} has a negative vertex count {n}")
        pos += 4
        if pos + 12 * n > len(buf):
            raise FormatError(path, f"truncated in strand {i} of {num} ({n} vertices announced)")
        counts[i], starts[i] = n, pos
        pos += 12 * n
    if pos != len(buf):
        raise FormatError(path, f"{len(buf) - pos} unexpected bytes after the last strand")
    return counts, starts


def write(path, curves: Curves, scale: float) -> None:
    """Write ``curves`` (metres) with positions divided by ``scale`` (metres per unit)."""
    pts = (curves.points.astype(np.float64) / scale).astype("<f4")
    chunks = [struct.pack("<i", len(curves))]
    o = curves.offsets
    for i, n in enumerate(curves.counts):
        chunks.append(struct.pack("<i", int(n)))
        chunks.append(pts[o[i] : o[i + 1]].tobytes())
    write_bytes_atomic(path, chunks)
