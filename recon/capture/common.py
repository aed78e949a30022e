"""What every camera source of :mod:`recon.capture` shares: the per-photo entry it
yields, one-line errors that name the view, finiteness checks, JSON reading."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prior import GroomfitError

__all__ = ["CameraEntry", "check_finite", "one_line", "read_json", "view_error"]


@dataclass
class CameraEntry:
    """One photo of a camera source.

    Attributes:
        path: the photo under ``images/``.
        build: called with the photo's ``(height, width)``; returns either a
            finished :class:`recon.camera.Camera` (pinhole, no resampling) or
            ``(pycolmap.Camera, R (3, 3), t (3,))`` (world-to-camera pose).
    """

    path: Path
    build: Callable[[int, int], object]


def view_error(stem: str, problem: str) -> GroomfitError:
    """The one-line error ``view '<stem>': <problem>``."""
    return GroomfitError(f"view {stem!r}: {problem}")


def one_line(e: BaseException) -> str:
    """The first line of an exception's message (its type name when empty)."""
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def check_finite(stem: str, what: str, *arrays) -> None:
    """Raise :func:`view_error` when any of ``arrays`` holds NaN or infinity."""
    for a in arrays:
        if not np.isfinite(np.asarray(a, dtype=np.float64)).all():
            raise view_error(stem, f"{what} has non-finite (NaN or infinite) pose or intrinsics")


def read_json(path: Path) -> dict:
    """The JSON object in ``path``, or a one-line error naming the file."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise GroomfitError(f"{path}: cannot read ({e.strerror})") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise GroomfitError(f"{path}: not valid JSON ({one_line(e)})") from None
    if not isinstance(data, dict):
        raise GroomfitError(f"{path}: expected a JSON object")
    return data
