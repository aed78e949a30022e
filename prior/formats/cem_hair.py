"""Cem Yuksel's ``.hair`` format (cyHairFile).

128-byte header: ``"HAIR"``, uint32 hair count, uint32 point count, uint32
array flags (1 segments, 2 points, 4 thickness, 8 transparency, 16 colour),
uint32 default segments, float default thickness, float default
transparency, float[3] default colour, char[88] info. Then the arrays that
the flags announce, in that order: uint16 segments per hair, float32 xyz per
point, float32 thickness per point, float32 transparency per point, float32
rgb per point. Thickness is read and written as the strand width.

groomfit writes ``groomfit units=<u>`` into the info field and reads it
back; other files have no units (guessed from size).
"""

from __future__ import annotations

import re
import struct

import numpy as np

from prior.formats.common import (
    FormatError,
    checked_curves,
    read_file_bytes,
    units_note,
    write_bytes_atomic,
)
from prior.strands import Curves

EXTENSIONS = (".hair",)
_HEADER = struct.Struct("<4s4If f3f88s")
_SEGMENTS, _POINTS, _THICKNESS, _TRANSPARENCY, _COLOR = 1, 2, 4, 8, 16


def read(path) -> tuple[Curves, float | None]:
    """Curves in file units and the file's metres per unit (None if unknown)."""
    buf = read_file_bytes(path)
    if len(buf) < _HEADER.size:
        raise FormatError(path, f"truncated: {len(buf)} bytes, shorter than the 128-byte header")
    magic, hairs, points, flags, d_seg, d_thick, _, *_, info = _HEADER.unpack_from(buf, 0)
    if magic != b"HAIR":
        raise FormatError(path, "not a .hair file (no HAIR signature)")
    if not flags & _POINTS:
        raise FormatError(path, "the file has no point array")
    pos = _HEADER.size

    def take(count: int, dtype: str, what: str) -> np.ndarray:
        nonlocal pos
        size = count * np.dtype(dtype).itemsize
        if pos + size > len(buf):
            raise FormatError(path, f"truncated in the {what} array")
        arr = np.frombuffer(buf, dtype=dtype, count=count, offset=pos)
        pos += size
        return arr

    if flags & _SEGMENTS:
        counts = take(hairs, "<u2", "segments").astype(np.int64) + 1
    elif 12 * hairs > len(buf) - pos:  # each hair has a point: bound it before np.full
        raise FormatError(path, f"header says {hairs} hairs but the file has {len(buf)} bytes")
    else:
        counts = np.full(hairs, d_seg + 1, dtype=np.int64)
    if int(counts.sum()) != points:
        raise FormatError(
            path, f"segments imply {int(counts.sum())} points but the header says {points}"
        )
    xyz = take(3 * points, "<f4", "point").reshape(-1, 3)
    widths = take(points, "<f4", "thickness") if flags & _THICKNESS else None
    if flags & _TRANSPARENCY:
        take(points, "<f4", "transparency")
    if flags & _COLOR:
        take(3 * points, "<f4", "colour")
    if pos != len(buf):
        raise FormatError(path, f"{len(buf) - pos} unexpected bytes after the arrays")
    if widths is None and d_thick > 0:
        widths = np.full(points, d_thick, dtype=np.float32)
    m = re.search(rb"groomfit units=(\w+)", info)
    units = m.group(1).decode("ascii", errors="replace") if m else None
    return checked_curves(path, xyz, counts, widths=widths), units_note(path, units)


def write(path, curves: Curves, scale: float, units: str) -> None:
    """Write ``curves`` (metres) in units of ``scale`` metres, named ``units``."""
    if (curves.counts - 1 > 0xFFFF).any():
        raise FormatError(path, ".hair stores at most 65536 points per strand")
    flags = _SEGMENTS | _POINTS | (_THICKNESS if curves.widths is not None else 0)
    info = f"groomfit units={units}".encode().ljust(88, b"\0")
    header = _HEADER.pack(
        b"HAIR", len(curves), len(curves.points), flags, 0, 1.0, 0.0, 0.0, 0.0, 0.0, info
    )
    chunks = [header, (curves.counts - 1).astype("<u2").tobytes()]
    chunks.append((curves.points.astype(np.float64) / scale).astype("<f4").tobytes())
    if curves.widths is not None:
        chunks.append((curves.widths.astype(np.float64) / scale).astype("<f4").tobytes())
    write_bytes_atomic(path, chunks)
