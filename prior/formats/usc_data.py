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
    floats = np.frombuffer(buf, dtype="<f4")
    # Vertex data sits between the int32 counts: gather the float runs at once.
    keep = counts > 0
    counts, starts = counts[keep], starts[keep]
    run = 3 * counts
    first = np.cumsum(run) - run  # where each run lands in the output
    index = np.repeat(starts // 4 - first, run) + np.arange(int(run.sum()))
    points = floats[index].reshape(-1, 3)
    return checked_curves(path, points, counts), None


def write(path, curves: Curves, scale: float) -> None:
    """Write ``curves`` (metres) with positions divided by ``scale`` (metres per unit)."""
    pts = (curves.points.astype(np.float64) / scale).astype("<f4")
    chunks = [struct.pack("<i", len(curves))]
    o = curves.offsets
    for i, n in enumerate(curves.counts):
        chunks.append(struct.pack("<i", int(n)))
        chunks.append(pts[o[i] : o[i + 1]].tobytes())
    write_bytes_atomic(path, chunks)
