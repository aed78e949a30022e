"""Shared pieces of the file-format modules: errors, validation, units, atomic writes."""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import socket
import stat
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from prior import GroomfitError
from prior.strands import Curves

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Metres per file unit."""


class FormatError(GroomfitError):
    """A file that cannot be read or written; the message names the file."""

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        self.path = os.fspath(path)
        self.problem = " ".join(str(problem).split())  # one line, whatever the library said
        super().__init__(f"{self.path}: {self.problem}")


@contextlib.contextmanager
def bad_bytes_as_format_error(path: str | os.PathLike) -> Iterator[None]:
    """Turn whatever a reader raises into a one-line FormatError.

    The readers check what they read; this is the net under those checks, so
    that damaged bytes never end in a traceback. The exception's type stays
    in the message so that a reader bug is still recognisable.
    """
    try:
        with np.errstate(all="ignore"):  # NaN and overflow in casts: refused by the checks
            yield
    except GroomfitError:
        raise
    except OSError as e:
        raise FormatError(path, f"cannot read ({e.strerror or e})") from None
    except Exception as e:
        raise FormatError(path, f"cannot read it ({library_error(e)})") from None


def library_error(e: BaseException) -> str:
    """``Type: first line`` of an exception (library messages run to many lines)."""
    lines = [line.strip() for line in str(e).splitlines() if line.strip()]
    return f"{type(e).__name__}: {lines[0]}" if lines else type(e).__name__


def checked_curves(
    path: str | os.PathLike,
    points: np.ndarray,
    counts: np.ndarray,
    *,
    widths: np.ndarray | None = None,
    root_uv: np.ndarray | None = None,
    guide: np.ndarray | None = None,
    where: str = "",
) -> Curves:
    """:class:`Curves` from a reader's arrays, or a FormatError saying what is wrong.

    Args:
        points: ``(P, 3)`` vertices; counts: ``(N,)`` vertices per curve, each >= 1,
            summing to P; widths: ``(P,)``; root_uv: ``(N, 2)``; guide: ``(N,)``.
        where: the part of the file they come from (e.g. a USD prim path).
    """
    at = f"{where}: " if where else ""
    counts = np.asarray(counts)
    if counts.ndim != 1:
        raise FormatError(path, f"{at}vertex counts are not a list")
    low = counts < 1
    if low.any():
        raise FormatError(
            path,
            f"{at}a curve has {int(counts[low][0])} vertices "
            f"({int(low.sum())} of {len(counts)} have fewer than 1)",
        )
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise FormatError(path, f"{at}points are not xyz triples (shape {points.shape})")
    total = int(counts.sum())
    if total != len(points):
        raise FormatError(
            path, f"{at}vertex counts sum to {total} but there are {len(points)} points"
        )
    for name, arr, shape in (
        ("widths", widths, (total,)),
        ("root_uv", root_uv, (len(counts), 2)),
        ("guide", guide, (len(counts),)),
    ):
        if arr is not None and np.shape(arr) != shape:
            raise FormatError(path, f"{at}{name} has shape {np.shape(arr)}, not {shape}")
    curves = Curves(points, counts, widths=widths, root_uv=root_uv, guide=guide)
    check_finite(curves, path)
    return curves


def units_note(path: str | os.PathLike, units: str | None) -> float | None:
    """Metres per unit of a ``groomfit units=<u>`` note (None: no note)."""
    if units is None:
        return None
    if units not in UNIT_SCALE:
        raise FormatError(path, f"unknown units {units!r} in its 'groomfit units=' note")
    return UNIT_SCALE[units]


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
    pts = np.asarray(points)  # min/max in the file's precision: no float64 copy of a big groom
    lo, hi = pts.min(axis=0).astype(np.float64), pts.max(axis=0).astype(np.float64)
    diag = float(np.linalg.norm(hi - lo))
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
    as it was. The written file keeps the mode and group of the ``path`` it
    replaces, or gets the umask's mode when ``path`` is new (``mkstemp``'s
    0600 would hide it from the rest of a capture team). A temporary left by a
    killed writer on this machine (its process gone) is removed by the next
    write of the same ``path``.
    """
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise FormatError(path, f"folder {path.parent} does not exist")
    if path.is_dir():
        raise FormatError(path, "is a folder, not a file")
    _remove_stale_temporaries(path)
    tmp_path = path.with_name(
        f"{_temp_prefix(path)}{os.getpid()}-{secrets.token_hex(4)}{path.suffix}"
    )
    try:
        os.close(os.open(tmp_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    except OSError as e:
        raise FormatError(path, f"cannot write ({e.strerror})") from None
    try:
        yield tmp_path
        _take_mode(tmp_path, path)
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def _temp_prefix(path: Path) -> str:
    """``.<name>.<host>-`` : the temporaries of ``path`` written on this machine."""
    return f".{path.name}.{socket.gethostname()}-"


def _remove_stale_temporaries(path: Path) -> None:
    prefix = _temp_prefix(path)
    pattern = re.compile(re.escape(prefix) + r"(\d+)-[0-9a-f]{8}" + re.escape(path.suffix) + "$")
    try:
        names = [p for p in path.parent.iterdir() if p.name.startswith(prefix)]
    except OSError:
        return
    for p in names:
        m = pattern.match(p.name)
        if m and not _alive(int(m.group(1))):
            p.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # someone else's process
    return True


_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    with _UMASK_LOCK:  # reading the umask means setting it
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def _take_mode(tmp: Path, target: Path) -> None:
    """Give ``tmp`` the mode (and group) of ``target``, or the umask's mode."""
    try:
        st = os.stat(target)
    except FileNotFoundError:
        os.chmod(tmp, 0o666 & ~_umask())
        return
    os.chmod(tmp, stat.S_IMODE(st.st_mode))
    with contextlib.suppress(OSError):  # the group is kept where we may set it
        os.chown(tmp, -1, st.st_gid)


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
