"""The head alignment result and its override file.

``X_capture = s * R @ (D * X_template) + t``: ``R (3, 3)`` a rotation, ``s`` a
uniform scale, ``t (3,)`` a translation and ``D = per_axis_scale (3,)`` an
optional per-axis head scale applied in the head frame *before* the
similarity. :class:`HeadAlignment` holds ``matrix = [[s R, t], [0, 1]] (4, 4)``
and ``D`` apart; :attr:`HeadAlignment.affine` is their product.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prior import GroomfitError
from recon.camera import Camera

__all__ = ["HeadAlignment", "load_head_alignment", "load_head_transform", "save_head_transform"]


@dataclass
class HeadAlignment:
    """Template head frame -> capture frame.

    ``X_capture = matrix @ [per_axis_scale * X_template, 1]``.

    Attributes:
        matrix: ``(4, 4)`` similarity ``[[s R, t], [0, 1]]``, capture units.
        scale: ``s`` (capture units per template metre).
        per_axis_scale: ``(3,)`` head-frame scale applied before ``matrix``.
        cost: final value of the alignment cost (dimensionless; lower is better;
            ``0`` for an override).
        method: ``"<cues>/<init>"``, cues joined by ``+`` from ``points``,
            ``silhouettes``, ``landmarks``; init one of ``umeyama``,
            ``search``; or ``"override"`` for a loaded file.
    """

    matrix: np.ndarray
    scale: float
    per_axis_scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    cost: float = 0.0
    method: str = ""

    @property
    def rotation(self) -> np.ndarray:
        """``(3, 3)`` rotation ``R``."""
        return self.matrix[:3, :3] / self.scale

    @property
    def translation(self) -> np.ndarray:
        """``(3,)`` translation ``t`` (capture units)."""
        return self.matrix[:3, 3].copy()

    @property
    def affine(self) -> np.ndarray:
        """``(4, 4)`` full template -> capture map (``matrix @ diag(D, 1)``)."""
        return self.matrix @ np.diag([*self.per_axis_scale, 1.0])

    def to_capture(self, points: np.ndarray) -> np.ndarray:
        """Template-frame ``points (..., 3)`` (m) -> capture frame ``(..., 3)``."""
        p = np.asarray(points, dtype=np.float64) * self.per_axis_scale
        return p @ self.matrix[:3, :3].T + self.matrix[:3, 3]

    def to_template(self, points: np.ndarray) -> np.ndarray:
        """Capture-frame ``points (..., 3)`` -> template frame ``(..., 3)`` (m)."""
        p = np.asarray(points, dtype=np.float64) - self.matrix[:3, 3]
        return (p @ self.rotation) / self.scale / self.per_axis_scale

    def head_frame_cameras(self, cameras: Sequence[Camera]) -> list[Camera]:
        """``cameras`` re-expressed in the template head frame (metres). The
        per-axis scale is not a similarity and stays with the head: the head
        seen by these cameras is the template scaled by ``per_axis_scale``."""
        inverse = np.linalg.inv(self.matrix)
        return [c.transformed(inverse) for c in cameras]


def save_head_transform(path, alignment: HeadAlignment) -> None:
    """Write ``{"matrix": [[4 x 4]], "per_axis_scale": [sx, sy, sz], ...}`` (JSON).

    The map is ``X_capture = matrix @ [per_axis_scale * X_template, 1]``;
    ``scale``, ``cost`` and ``method`` are written for information only.
    """
    data = {
        "matrix": np.asarray(alignment.matrix, dtype=float).tolist(),
        "per_axis_scale": np.asarray(alignment.per_axis_scale, dtype=float).tolist(),
        "scale": float(alignment.scale),
        "cost": float(alignment.cost),
        "method": alignment.method,
    }
    Path(path).write_text(json.dumps(data, indent=2) + "\n")


def load_head_alignment(path) -> HeadAlignment:
    """Read a head-transform override file (see :func:`save_head_transform`).

    ``per_axis_scale`` is optional (default ones). Raises :class:`GroomfitError`
    for an unreadable file, a matrix that is not ``4 x 4``, not finite, or not
    a similarity with positive scale (``[[s R, t], [0, 0, 0, 1]]``, ``R`` a
    rotation to 1e-4), or a per-axis scale that is not 3 positive numbers.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise GroomfitError(f"head transform {path}: cannot read JSON ({e})") from None
    if not isinstance(data, dict) or "matrix" not in data:
        raise GroomfitError(f"head transform {path}: expected an object with a 'matrix' key")
    try:
        m = np.asarray(data["matrix"], dtype=np.float64)
        d = np.asarray(data.get("per_axis_scale", [1.0, 1.0, 1.0]), dtype=np.float64)
    except (TypeError, ValueError):
        raise GroomfitError(
            f"head transform {path}: matrix and per_axis_scale must be numbers"
        ) from None
    if m.shape != (4, 4):
        raise GroomfitError(f"head transform {path}: matrix must be 4 x 4, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise GroomfitError(f"head transform {path}: matrix has non-finite values")
    if d.shape != (3,) or not np.isfinite(d).all() or (d <= 0).any():
        raise GroomfitError(f"head transform {path}: per_axis_scale must be 3 positive numbers")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise GroomfitError(f"head transform {path}: last matrix row must be [0, 0, 0, 1]")
    a = m[:3, :3]
    det = np.linalg.det(a)
    s = np.cbrt(det) if det > 0 else 0.0
    if s <= 0 or not np.allclose(a.T @ a / (s * s), np.eye(3), atol=1e-4):
        raise GroomfitError(
            f"head transform {path}: matrix is not a similarity (s * rotation, s > 0)"
        )
    return HeadAlignment(m, float(s), d, 0.0, "override")


def load_head_transform(path) -> np.ndarray:
    """The ``(4, 4)`` template -> capture affine of an override file, per-axis
    scale included (``matrix @ diag(sx, sy, sz, 1)``)."""
    return load_head_alignment(path).affine
