"""Strand containers and arc-length resampling.

Two containers hold the same kind of data in the two forms the project needs:

* :class:`Curves` -- ragged polylines as files store them (numpy, any number
  of points per curve). Every reader returns one, every writer takes one, so
  converting between formats loses nothing.
* :class:`Strands` -- uniform strands as the models use them (torch,
  ``(N, L, 3)``, by default L = 100 points uniform in arc length).

Both are in metres. ``Strands.from_curves`` / ``Strands.to_curves`` convert.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch

from prior import GroomfitError

NUM_POINTS = 100
"""Points per strand after resampling (paper: N_s = 100)."""


def _checked_polylines(points, counts) -> tuple[np.ndarray, np.ndarray]:
    """``(P, 3)`` float64 points and ``(N,)`` int64 counts, or ValueError."""
    points = np.asarray(points, dtype=np.float64)
    counts = np.asarray(counts, dtype=np.int64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (P, 3), got {points.shape}")
    if counts.ndim != 1 or (counts < 1).any() or counts.sum() != len(points):
        raise ValueError("counts must be >= 1 and sum to len(points)")
    return points, counts


def resample_polylines(
    points: np.ndarray,
    counts: np.ndarray,
    num_points: int,
    values: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Resample ragged polylines uniformly by arc length.

    Args:
        points: ``(P, 3)`` concatenated polyline vertices.
        counts: ``(N,)`` vertices per polyline, each >= 1, summing to P.
        num_points: points per output polyline (>= 2).
        values: optional ``(P,)`` or ``(P, C)`` per-vertex values (e.g. widths)
            interpolated at the same arc-length positions.

    Returns:
        ``(N, num_points, 3)`` float64 points, and the resampled values
        ``(N, num_points[, C])`` or None. Point 0 is each polyline's first
        vertex and the last point its last vertex. A polyline of zero length
        (or of one vertex) becomes ``num_points`` copies of its first vertex.
    """
    points, counts = _checked_polylines(points, counts)
    if num_points < 2:
        raise ValueError("num_points must be >= 2")
    n = len(counts)
    if n == 0:
        empty = None if values is None else np.zeros((0, num_points) + np.shape(values)[1:])
        return np.zeros((0, num_points, 3)), empty
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    strand_of_point = np.repeat(np.arange(n), counts)

    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)  # (P-1,) incl. seams
    seg = np.concatenate([[0.0], seg])
    seg[starts] = 0.0  # no length across the seam between two polylines
    arc = np.cumsum(seg)
    arc -= arc[starts][strand_of_point]  # per-polyline arc length, 0 at the root
    ends = starts + counts - 1
    total = arc[ends]  # (N,)

    # One global monotone key: polylines laid end to end with a gap of 1.
    offset = np.concatenate([[0.0], np.cumsum(total + 1.0)[:-1]])
    key = arc + offset[strand_of_point]
    frac = np.linspace(0.0, 1.0, num_points)
    target = frac[None, :] * total[:, None] + offset[:, None]  # (N, num_points)
    idx = np.searchsorted(key, target, side="right") - 1
    idx = np.clip(idx, starts[:, None], np.maximum(ends - 1, starts)[:, None])
    nxt = np.minimum(idx + 1, ends[:, None])
    span = key[nxt] - key[idx]
    w = np.where(span > 0, (target - key[idx]) / np.where(span > 0, span, 1.0), 0.0)
    w = np.clip(w, 0.0, 1.0)
    # Snap the ends exactly: floating-point arc sums must not move roots or tips.
    w[:, 0] = 0.0
    idx[:, 0] = nxt[:, 0] = starts
    long_enough = total > 0
    idx[long_enough, -1] = nxt[long_enough, -1] = ends[long_enough]

    def lerp(a: np.ndarray) -> np.ndarray:
        ww = w.reshape(w.shape + (1,) * (a.ndim - 1))
        return (1.0 - ww) * a[idx] + ww * a[nxt]

    vals = None if values is None else lerp(np.asarray(values, dtype=np.float64))
    return lerp(points), vals


def resample_by_spacing(points: np.ndarray, counts: np.ndarray, spacing: float,
                        max_points: int = 2000) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Resample ragged polylines by arc length so that no two successive points
    are more than ``spacing`` apart (and at most ``max_points`` per polyline).

    For comparing grooms as point sets whatever their vertex counts: a file
    that stores a strand as 20 vertices 13 mm apart describes the same curve as
    one with 300 (a metric at 3 mm must see the curve, not the vertices).

    Args:
        points: ``(P, 3)`` concatenated vertices; ``counts (N,)`` per polyline.
        spacing: the largest gap (units of ``points``), > 0.

    Returns:
        ``(P', 3)`` float64 points and ``(N,)`` counts (each >= 2; roots and tips kept).
    """
    points, counts = _checked_polylines(points, counts)
    if not spacing > 0:
        raise ValueError("spacing must be > 0")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1) if len(points) > 1 else np.zeros(0)
    seg = np.concatenate([seg, [0.0]])
    seg[starts + counts - 1] = 0.0  # no length across the seam to the next polyline
    length = np.add.reduceat(seg, starts) if len(counts) else np.zeros(0)
    need = np.clip(np.ceil(length / spacing).astype(np.int64) + 1, 2, max_points)
    out = [None] * len(counts)
    for n in np.unique(need):
        pick = np.flatnonzero(need == n)
        sub = np.concatenate([np.arange(starts[i], starts[i] + counts[i]) for i in pick])
        res, _ = resample_polylines(points[sub], counts[pick], int(n))
        for j, i in enumerate(pick):
            out[i] = res[j]
    if not out:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    return np.concatenate(out), need


def catmull_rom_polylines(
    points: np.ndarray,
    counts: np.ndarray,
    samples_per_segment: int = 16,
    values: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Densify ragged polylines along a centripetal Catmull-Rom spline through their vertices.

    A coarse polyline (a 21-vertex strand with five vertices per wave) is the
    control polygon of a smooth curve in most DCC tools; resampling its
    straight segments puts corners into the strand. This samples the
    centripetal spline (alpha = 0.5: no cusps or self-loops within a segment)
    ``samples_per_segment`` times per segment; the ends are extended by
    reflecting the neighbouring vertex. Every input vertex is kept, so
    :func:`resample_polylines` of the result keeps roots and tips.

    Args:
        points: ``(P, 3)`` concatenated vertices; counts: ``(N,)`` vertices per polyline.
        values: optional ``(P,)`` or ``(P, C)`` per-vertex values, interpolated linearly.

    Returns:
        ``(P', 3)`` points, ``(N,)`` counts (``(c - 1) * samples_per_segment + 1``;
        polylines of fewer than 3 vertices are returned unchanged) and the values.
    """
    points, counts = _checked_polylines(points, counts)
    if samples_per_segment < 1:
        raise ValueError("samples_per_segment must be >= 1")
    vals = None if values is None else np.asarray(values, dtype=np.float64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    out_counts = np.where(counts >= 3, (counts - 1) * samples_per_segment + 1, counts)
    out_starts = np.concatenate([[0], np.cumsum(out_counts)[:-1]]).astype(np.int64)
    out = np.zeros((int(out_counts.sum()), 3))
    out_vals = None if vals is None else np.zeros((len(out),) + vals.shape[1:])
    u = np.arange(samples_per_segment) / samples_per_segment  # (S,) within a segment
    for c in np.unique(counts):
        rows = np.flatnonzero(counts == c)
        idx = starts[rows, None] + np.arange(c)[None]  # (R, c)
        dst = out_starts[rows, None] + np.arange(out_counts[rows[0]])[None]
        if c < 3:
            out[dst] = points[idx]
            if vals is not None:
                out_vals[dst] = vals[idx]
            continue
        p = points[idx]  # (R, c, 3)
        ext = np.concatenate([2 * p[:, :1] - p[:, 1:2], p, 2 * p[:, -1:] - p[:, -2:-1]], axis=1)
        dt = np.sqrt(np.linalg.norm(np.diff(ext, axis=1), axis=-1))  # (R, c+1) centripetal
        dt = np.maximum(dt, 1e-9)
        t = np.concatenate([np.zeros((len(rows), 1)), np.cumsum(dt, axis=1)], axis=1)
        # segment k runs from vertex k to k+1, controls ext[k..k+3] at knots t[k..k+3]
        k = np.arange(c - 1)
        t0, t1, t2, t3 = (t[:, k + j][..., None] for j in range(4))  # (R, c-1, 1)
        q0, q1, q2, q3 = (ext[:, k + j][..., None, :] for j in range(4))  # (R, c-1, 1, 3)
        tt = t1 + (t2 - t1) * u  # (R, c-1, S)

        def mix(a, b, ta, tb, tt=tt):
            w = ((tt - ta) / (tb - ta))[..., None]
            return (1 - w) * a + w * b

        a1, a2, a3 = mix(q0, q1, t0, t1), mix(q1, q2, t1, t2), mix(q2, q3, t2, t3)
        b1, b2 = mix(a1, a2, t0, t2), mix(a2, a3, t1, t3)
        curve = mix(b1, b2, t1, t2).reshape(len(rows), -1, 3)
        out[dst] = np.concatenate([curve, p[:, -1:]], axis=1)
        if vals is not None:
            v = vals[idx]
            lo, hi = v[:, :-1], v[:, 1:]
            uu = u.reshape((1, 1, -1) + (1,) * (v.ndim - 2))
            seg = (1 - uu) * lo[:, :, None] + uu * hi[:, :, None]
            out_vals[dst] = np.concatenate(
                [seg.reshape((len(rows), -1) + v.shape[2:]), v[:, -1:]], axis=1
            )
    return out, out_counts, out_vals


@dataclass
class Curves:
    """Ragged polylines in metres, as stored in files.

    Attributes:
        points: ``(P, 3)`` float32, all vertices, curve after curve.
        counts: ``(N,)`` int64, vertices per curve (>= 1).
        widths: ``(P,)`` float32 per-vertex width in metres, or None.
        root_uv: ``(N, 2)`` float32 scalp UV of each root in [0, 1], or None.
        guide: ``(N,)`` bool, True for guide strands, or None.
    """

    points: np.ndarray
    counts: np.ndarray
    widths: np.ndarray | None = None
    root_uv: np.ndarray | None = None
    guide: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.points = np.ascontiguousarray(self.points, dtype=np.float32).reshape(-1, 3)
        self.counts = np.ascontiguousarray(self.counts, dtype=np.int64).reshape(-1)
        if (self.counts < 1).any():
            raise ValueError("every curve needs at least one vertex")
        if int(self.counts.sum()) != len(self.points):
            raise ValueError(
                f"counts sum to {int(self.counts.sum())} but there are {len(self.points)} points"
            )
        if self.widths is not None:
            self.widths = np.ascontiguousarray(self.widths, dtype=np.float32).reshape(-1)
            if len(self.widths) != len(self.points):
                raise ValueError("widths must have one value per vertex")
        if self.root_uv is not None:
            self.root_uv = np.ascontiguousarray(self.root_uv, dtype=np.float32).reshape(-1, 2)
            if len(self.root_uv) != len(self.counts):
                raise ValueError("root_uv must have one row per curve")
        if self.guide is not None:
            self.guide = np.ascontiguousarray(self.guide, dtype=bool).reshape(-1)
            if len(self.guide) != len(self.counts):
                raise ValueError("guide must have one flag per curve")

    def __len__(self) -> int:
        return len(self.counts)

    @property
    def offsets(self) -> np.ndarray:
        """``(N + 1,)`` start index of each curve in ``points``, then P."""
        return np.concatenate([[0], np.cumsum(self.counts)])

    def curve(self, i: int) -> np.ndarray:
        """``(counts[i], 3)`` vertices of curve i."""
        o = self.offsets
        return self.points[o[i] : o[i + 1]]

    def uniform_count(self) -> int | None:
        """The shared vertex count if every curve has the same, else None."""
        if len(self.counts) and (self.counts == self.counts[0]).all():
            return int(self.counts[0])
        return None

    @staticmethod
    def cat(items: Sequence[Curves]) -> Curves:
        """Concatenate curve sets; an attribute missing from any part is dropped."""
        if not items:
            raise ValueError("nothing to concatenate")
        if len(items) == 1:
            return items[0]

        def join(name):
            vals = [getattr(c, name) for c in items]
            return None if any(v is None for v in vals) else np.concatenate(vals)

        return Curves(
            np.concatenate([c.points for c in items]),
            np.concatenate([c.counts for c in items]),
            join("widths"),
            join("root_uv"),
            join("guide"),
        )

    def transformed(self, scale: float = 1.0, offset=(0.0, 0.0, 0.0)) -> Curves:
        """A copy with ``points * scale + offset`` (widths scaled too)."""
        pts = self.points.astype(np.float64) * scale + np.asarray(offset, dtype=np.float64)
        widths = None if self.widths is None else self.widths * np.float32(scale)
        return replace(self, points=pts.astype(np.float32), widths=widths)


@dataclass
class Strands:
    """Uniform strands in metres, as the models use them.

    Attributes:
        points: ``(N, L, 3)`` float tensor; point 0 is the root.
        root_uv: ``(N, 2)`` scalp UV of each root in [0, 1], or None.
        widths: ``(N, L)`` per-vertex width in metres, or None.
    """

    points: torch.Tensor
    root_uv: torch.Tensor | None = None
    widths: torch.Tensor | None = None

    def __post_init__(self) -> None:
        p = self.points
        if not isinstance(p, torch.Tensor):
            p = self.points = torch.as_tensor(np.asarray(p), dtype=torch.float32)
        if p.ndim != 3 or p.shape[-1] != 3:
            raise ValueError(f"Strands.points must be (N, L, 3), got {tuple(p.shape)}")
        if self.root_uv is not None:
            self.root_uv = torch.as_tensor(self.root_uv, device=p.device, dtype=p.dtype)
            if self.root_uv.shape != (p.shape[0], 2):
                raise ValueError(f"root_uv must be ({p.shape[0]}, 2)")
        if self.widths is not None:
            self.widths = torch.as_tensor(self.widths, device=p.device, dtype=p.dtype)
            if self.widths.shape != p.shape[:2]:
                raise ValueError(f"widths must be {tuple(p.shape[:2])}")

    def __len__(self) -> int:
        return self.points.shape[0]

    @property
    def num_points(self) -> int:
        return self.points.shape[1]

    @property
    def roots(self) -> torch.Tensor:
        """``(N, 3)`` root positions."""
        return self.points[:, 0]

    def __getitem__(self, index) -> Strands:
        """Select strands by int, slice, bool mask or index tensor."""
        if isinstance(index, int):
            index = slice(index, index + 1 if index != -1 else None)
        return Strands(
            self.points[index],
            None if self.root_uv is None else self.root_uv[index],
            None if self.widths is None else self.widths[index],
        )

    def to(self, device=None, dtype=None) -> Strands:
        def move(t):
            return None if t is None else t.to(device=device, dtype=dtype)

        return Strands(move(self.points), move(self.root_uv), move(self.widths))

    @staticmethod
    def cat(items: Sequence[Strands]) -> Strands:
        """Concatenate strand sets with the same number of points per strand."""
        if not items:
            raise ValueError("nothing to concatenate")
        if len({s.num_points for s in items}) != 1:
            raise ValueError("all strand sets must have the same number of points")

        def join(name):
            parts = [getattr(s, name) for s in items]
            if any(p is None for p in parts):
                return None
            return torch.cat(parts)

        return Strands(torch.cat([s.points for s in items]), join("root_uv"), join("widths"))

    def lengths(self) -> torch.Tensor:
        """``(N,)`` arc length of each strand in metres."""
        return (self.points[:, 1:] - self.points[:, :-1]).norm(dim=-1).sum(dim=-1)

    def resample(self, num_points: int = NUM_POINTS) -> Strands:
        """Strands resampled uniformly by arc length to ``num_points`` points."""
        n, length, _ = self.points.shape
        pts, widths = resample_polylines(
            self.points.detach().cpu().double().reshape(-1, 3).numpy(),
            np.full(n, length),
            num_points,
            None if self.widths is None else self.widths.detach().cpu().reshape(-1).numpy(),
        )
        like = dict(device=self.points.device, dtype=self.points.dtype)
        return Strands(
            torch.as_tensor(pts, **like),
            self.root_uv,
            None if widths is None else torch.as_tensor(widths, **like),
        )

    @classmethod
    def from_curves(
        cls, curves: Curves, num_points: int | None = NUM_POINTS, smooth: bool = False
    ) -> Strands:
        """Uniform strands from ragged curves.

        With ``num_points=None`` the curves must all have the same vertex count
        and are taken as they are (no resampling); otherwise every curve is
        resampled by arc length to ``num_points`` points: along its straight
        segments, or with ``smooth`` along the Catmull-Rom spline through its
        vertices (:func:`catmull_rom_polylines`).
        """
        if smooth and num_points is not None:
            pts, counts, widths = catmull_rom_polylines(
                curves.points, curves.counts, values=curves.widths
            )
            curves = replace(curves, points=pts, counts=counts, widths=widths)
        if num_points is None:
            count = curves.uniform_count()
            if count is None:
                raise GroomfitError("curves have different vertex counts; give num_points")
            pts = curves.points.reshape(len(curves), count, 3)
            widths = None if curves.widths is None else curves.widths.reshape(len(curves), count)
        else:
            pts, widths = resample_polylines(
                curves.points, curves.counts, num_points, curves.widths
            )
        return cls(
            torch.as_tensor(np.asarray(pts, dtype=np.float32)),
            None if curves.root_uv is None else torch.tensor(curves.root_uv),
            None if widths is None else torch.as_tensor(np.asarray(widths, dtype=np.float32)),
        )

    def to_curves(self, guide: bool | None = None) -> Curves:
        """Ragged curves (every curve with ``num_points`` vertices).

        Args:
            guide: when given, every curve is flagged as guide (True) or not.
        """
        n, length, _ = self.points.shape
        return Curves(
            points=self.points.detach().cpu().float().reshape(-1, 3).numpy(),
            counts=np.full(n, length),
            widths=None if self.widths is None else self.widths.detach().cpu().reshape(-1).numpy(),
            root_uv=None if self.root_uv is None else self.root_uv.detach().cpu().numpy(),
            guide=None if guide is None else np.full(n, guide),
        )
