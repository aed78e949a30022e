"""Groom file formats: one module per format, one entry point for all.

``read_curves(path)`` returns :class:`prior.strands.Curves` in metres;
``write_curves(path, curves, units=...)`` writes any format, chosen by the
file extension. Writers are atomic (temporary file + rename); readers
validate units, counts, lengths and values and raise :class:`FormatError`
with one line naming the file and the problem. Whatever else a reader or
writer raises on damaged bytes or a failing disk also becomes that one line.

============  =========  =====  ===================================
extension     read       write  units in the file
============  =========  =====  ===================================
.data         yes        yes    none (guessed from size)
.hair         yes        yes    groomfit writes them in the info field
.ply          yes        yes    ``comment groomfit units=...``
.usd/a/c      yes        yes    stage metersPerUnit
.abc          yes [1]_   yes    ``groomfit_units`` param, else guessed
.tfx          yes        no     none (guessed from size)
============  =========  =====  ===================================

.. [1] with the optional ``alembic`` extra.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from prior.formats import alembic, cem_hair, ply, tfx, usc_data, usd
from prior.formats.common import (
    FormatError,
    bad_bytes_as_format_error,
    check_finite,
    check_units,
    guess_units,
)
from prior.strands import Curves

__all__ = [
    "FormatError",
    "read_curves",
    "read_curves_with_units",
    "write_curves",
    "READ_EXTENSIONS",
    "WRITE_EXTENSIONS",
]

_READERS = {
    ext: m.read for m in (usc_data, cem_hair, ply, usd, alembic, tfx) for ext in m.EXTENSIONS
}
READ_EXTENSIONS = tuple(sorted(_READERS))
WRITE_EXTENSIONS = tuple(
    sorted(ext for m in (usc_data, cem_hair, ply, usd, alembic) for ext in m.EXTENSIONS)
)


def _extension(path: str | os.PathLike, known: tuple[str, ...], verb: str) -> str:
    ext = Path(path).suffix.lower()
    if ext not in known:
        raise FormatError(
            path, f"cannot {verb} '{ext or 'no extension'}' files; use one of {', '.join(known)}"
        )
    return ext


def read_curves(path: str | os.PathLike, units: str | None = None) -> Curves:
    """Read a groom file into curves in metres (see :func:`read_curves_with_units`)."""
    return read_curves_with_units(path, units)[0]


def read_curves_with_units(
    path: str | os.PathLike, units: str | None = None
) -> tuple[Curves, float, str]:
    """Read a groom file into curves in metres, saying how its units were found.

    Args:
        path: file to read; the format follows the extension.
        units: the file's units (``m``, ``cm``, ``mm``), overriding what the
            file says. None: what the file says, else a guess from the groom's
            size (:func:`prior.formats.common.guess_units`).

    Returns:
        The curves in metres, the file's metres per unit, and how that was
        decided: ``"given"``, ``"stored"`` or ``"guessed"``.
    """
    ext = _extension(path, READ_EXTENSIONS, "read")
    if units is not None:
        check_units(units)
    with bad_bytes_as_format_error(path):
        curves, declared = _READERS[ext](path)
    if len(curves) == 0:
        raise FormatError(path, "the file holds no strands")
    if units is not None:
        scale, how = check_units(units), "given"
    elif declared is not None:
        scale, how = declared, "stored"
    else:
        scale, how = check_units(guess_units(curves.points)), "guessed"
    if scale != 1.0:
        with np.errstate(over="ignore", invalid="ignore"):
            curves = curves.transformed(scale)
        check_finite(curves, path)  # a huge metersPerUnit overflows float32
    return curves, scale, how


def write_curves(path: str | os.PathLike, curves: Curves, units: str = "m") -> None:
    """Write curves (metres) to ``path`` in ``units``; the format follows the extension."""
    ext = _extension(path, WRITE_EXTENSIONS, "write")
    scale = check_units(units)
    try:
        _write(ext, path, curves, scale, units)
    except OSError as e:  # a disk that fills up or goes away while writing
        raise FormatError(path, f"cannot write ({e.strerror or e})") from None


def _write(ext: str, path, curves: Curves, scale: float, units: str) -> None:
    if ext in usc_data.EXTENSIONS:
        usc_data.write(path, curves, scale)
    elif ext in cem_hair.EXTENSIONS:
        cem_hair.write(path, curves, scale, units)
    elif ext in ply.EXTENSIONS:
        ply.write(path, curves, scale, units)
    elif ext in usd.EXTENSIONS:
        usd.write(path, curves, scale)
    else:
        alembic.write(path, curves, scale, units)
