"""Calling the C++ format libraries (usd-core, Alembic) on untrusted bytes.

They print warnings straight to file descriptor 2, which would break the
one-line error of a damaged file, and Alembic's Ogawa reader can crash the
process on one. :func:`quiet_stderr` drops the printing;
:func:`in_child` runs a reader in a forked child, so that a crash costs a
one-line :class:`FormatError` instead of the process.
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import pickle
import signal
import sys
from collections.abc import Callable, Iterator
from typing import Any

from prior import GroomfitError
from prior.formats.common import FormatError, library_error

__all__ = ["quiet_stderr", "in_child"]


@contextlib.contextmanager
def quiet_stderr() -> Iterator[None]:
    """Send what C/C++ code writes to file descriptor 2 to /dev/null meanwhile."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real stderr (embedded): nothing to protect
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def in_child(path: str | os.PathLike, library: str, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` in a forked child process, its result pickled back.

    A GroomfitError in the child is raised here again, as it was; any
    other exception becomes a FormatError naming ``path``; a child killed by
    a signal (a segfault in ``library``) becomes "``library`` crashed
    reading it". Without ``os.fork`` (Windows) ``fn`` runs here.
    """
    if not hasattr(os, "fork"):
        return fn(*args)
    sys.stdout.flush()
    sys.stderr.flush()
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child; coverage does not follow forks
        code = 1
        try:
            faulthandler.disable()  # a crash is expected here and reported by the parent
            os.close(read_end)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 2)
            try:
                result = ("ok", fn(*args))
            except FormatError as e:
                result = ("format", (e.path, e.problem))
            except GroomfitError as e:
                result = ("groomfit", str(e))
            except Exception as e:
                result = ("error", library_error(e))
            with os.fdopen(write_end, "wb") as f:
                pickle.dump(result, f, protocol=pickle.HIGHEST_PROTOCOL)
            code = 0
        finally:
            os._exit(code)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as f:
        data = f.read()
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status) or not data:
        sig = os.WTERMSIG(status) if os.WIFSIGNALED(status) else None
        name = signal.Signals(sig).name if sig else f"exit {os.WEXITSTATUS(status)}"
        raise FormatError(path, f"{library} crashed reading it ({name}); the file is damaged")
    kind, value = pickle.loads(data)
    if kind == "format":
        raise FormatError(*value)
    if kind == "groomfit":
        raise GroomfitError(value)
    if kind == "error":
        raise FormatError(path, f"{library} cannot read it ({value})")
    return value
