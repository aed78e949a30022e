"""AMD TressFX ``.tfx`` (read only), versions 3 and 4.

Binary header (little-endian): float version, uint32 strand count, uint32
vertices per strand, then uint32 byte offsets of the vertex positions,
strand UVs, vertex UVs, strand thickness and vertex colours (0 = absent),
and 32 reserved uint32 (160 bytes in all). Positions are float4 per vertex,
``w`` = 0 for fixed (root) vertices and 1 for free ones. Every strand has the
same vertex count. No units are stored (guessed from size).
"""

from __future__ import annotations

import struct

import numpy as np

from prior.formats.common import FormatError, checked_curves, read_file_bytes
from prior.strands import Curves

EXTENSIONS = (".tfx",)
_HEADER = struct.Struct("<f7I32I")


def read(path) -> tuple[Curves, float | None]:
    """Curves in file units and the file's metres per unit (None if unknown)."""
    buf = read_file_bytes(path)
    if len(buf) < _HEADER.size:
        raise FormatError(path, f"truncated: {len(buf)} bytes, shorter than the 160-byte header")
    version, strands, per_strand, off_pos, off_suv, *_ = _HEADER.unpack_from(buf, 0)
    if not (3.0 <= version < 5.0):
        raise FormatError(path, f"unsupported TressFX version {version:g} (3.x and 4.x are read)")
    if strands == 0 or per_strand < 2:
        raise FormatError(path, f"{strands} strands of {per_strand} vertices: nothing to read")
    if off_pos == 0:
        off_pos = _HEADER.size
    count = strands * per_strand
    if off_pos + 16 * count > len(buf):
        raise FormatError(
            path,
            f"truncated: {strands} x {per_strand} float4 vertices need more than {len(buf)} bytes",
        )
    xyzw = np.frombuffer(buf, dtype="<f4", count=4 * count, offset=off_pos).reshape(-1, 4)
    root_uv = None
    if off_suv and off_suv + 8 * strands <= len(buf):
        root_uv = np.frombuffer(buf, dtype="<f4", count=2 * strands, offset=off_suv).reshape(-1, 2)
    counts = np.full(strands, per_strand)
    return checked_curves(path, xyzw[:, :3], counts, root_uv=root_uv), None
