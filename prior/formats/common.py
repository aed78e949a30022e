"""Shared pieces of the file-format modules: errors, units, atomic writes."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from prior import GroomfitError

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Metres per file unit."""


class FormatError(GroomfitError):
    """A file that cannot be read or written; the message names the file."""

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        super().__init__(f"{os.fspath(path)}: {problem}")


def check_finite(curves, path) -> None:
    """Raise FormatError naming ``path`` if any value of ``curves`` is NaN or infinite."""
    for name in ("points", "widths", "root_uv"):
        arr = getattr(curves, name)
        if arr is not None and not np.isfinite(arr).all():
            bad = int((~np.isfinite(arr)).reshape(len(arr), -1).any(axis=1).sum())
            raise FormatError(path, f"{bad} {name} entries are NaN or infinite")


def check_units(units: str) -> float:
    """Metres per unit for a unit name (``m``, ``cm``, ``mm``)."""
    if units not in UNIT_SCALE:
        raise GroomfitError(f"unknown units {units!r}; use one of {', '.join(UNIT_SCALE)}")
    return UNIT_SCALE[units]


def guess_units(points: np.ndarray) -> str:
    """Guess the units of a groom from its size.

    A groom's bounding-box diagonal is roughly 0.15-2 m: under 5 units is
    taken as metres, under 200 as centimetres, otherwise millimetres.
    """
    if len(points) == 0:
        return "m"
    diag = float(np.linalg.norm(np.ptp(np.asarray(points, dtype=np.float64), axis=0)))
    if diag < 5.0:
        return "m"
    if diag < 200.0:
        return "cm"
    return "mm"


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``.

    The temporary file keeps the suffix of ``path`` (libraries such as USD
    choose the encoding from it). On error it is removed and ``path`` is left
    as it was.
    """
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise FormatError(path, f"folder {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | os.PathLike, chunks: list[bytes]) -> None:
    """Write ``chunks`` to ``path`` atomically."""
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        for chunk in chunks:
            f.write(chunk)


def read_file_bytes(path: str | os.PathLike) -> bytes:
    """The whole file, or a FormatError that names it."""
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise FormatError(path, "no such file") from None
    except IsADirectoryError:
        raise FormatError(path, "is a folder, not a file") from None
    except OSError as e:
        raise FormatError(path, f"cannot read ({e.strerror})") from None
