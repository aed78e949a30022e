"""Strands grown through the hair volume along the 3D line field, and the
choice, strand by strand, between a fitted strand and a grown one.

The prior's strands end where its recipes end: on real hair they are too
short and their inner layers run the prior's way, not the hair's. The line
field (:mod:`recon.geometry.lines`) knows the strands' direction on the outer
surface; this module carries it into the volume and follows it, as
orientation-field hair capture does (strands traced from the scalp through a
3D orientation volume until they leave the hair):

* :class:`OrientationField`: an undirected direction per occupied voxel, the
  structure tensor ``Σ w t tᵀ`` of the ``k`` nearest line points with weights
  ``1 / (d² + voxel²)``: on the surface the local tangents, inside the hair
  those of the nearest surface.
* :func:`grow`: from each root along its start direction, ``step`` at a
  time; each step turns half-way towards the field's principal direction (a
  few power iterations of the tensor, seeded with the current direction, so
  the sign carries over), and a strand stops once it has been outside the
  volume for ``patience`` steps (its tip is trimmed back to its last point
  inside).
* :func:`evidence`: how much of a strand the line field confirms minus how
  much it contradicts (millimetres): a point within ``radius`` of a line
  point agrees when the tangents are within ``max_angle`` (of any of the
  4 nearest such line points), disagrees otherwise. Unseen points count for
  neither, so a strand is not rewarded for being short or penalised for
  running through the unseen inside. Lying outside the volume is no
  evidence: the masks that carve it miss sparse hair (thin tips, loose
  strands), and there the fitted strands are right (long_wavy: the
  strands replaced for lying outside were 88 % precise, their grown
  replacements 50 %); the fit's mask terms judge the silhouette already.
* :func:`choose`: the fitted strand stands unless the line field
  contradicts it; then a grown strand the line field confirms replaces it.
  :func:`regrow` applies the rule and grows only the contradicted strands
  (most are not: 80-98 % on the bench scenes), the same result for a
  fraction of the work.
* :func:`grow_guides`: guides grown from the guide texels' roots, which
  the prior encodes into one more starting hairstyle (stage 2): a start
  from the capture itself, for hair that no recipe resembles.
* :func:`grow_strands`: stage 5b over a whole groom, in chunks, keeping a
  fitted strand where its grown one would enter the head.

Everything is in the fit frame (metres).
"""

from __future__ import annotations

import numpy as np
import torch

from prior import GroomfitError

__all__ = [
    "OrientationField",
    "choose",
    "evidence",
    "grow",
    "grow_guides",
    "grow_strands",
    "regrow",
]

_PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))  # the tensor's 6 entries


class OrientationField:
    """Undirected strand directions on the hair volume's voxels.

    Args:
        volume: the :class:`recon.geometry.volume.Volume`.
        points: ``(N, 3)`` line points; ``tangents (N, 3)`` unit, undirected.
        k: line points averaged per voxel.
    """

    def __init__(self, volume, points: np.ndarray, tangents: np.ndarray, k: int = 16) -> None:
        from scipy.spatial import cKDTree

        points = np.asarray(points, np.float64).reshape(-1, 3)
        tangents = np.asarray(tangents, np.float64).reshape(-1, 3)
        if len(points) != len(tangents):
            raise ValueError(f"{len(points)} line points but {len(tangents)} tangents")
        if not len(points):
            raise GroomfitError("no line points: the hair's direction is unknown")
        self.occupied = torch.from_numpy(np.ascontiguousarray(volume.occupied))
        self.origin = torch.as_tensor(volume.origin, dtype=torch.float32)
        self.voxel = float(volume.voxel)
        cells = np.argwhere(volume.occupied)
        tree = cKDTree(points)
        k = min(k, len(points))
        tensors = np.zeros((*volume.occupied.shape, 6), np.float32)
        for i in range(0, len(cells), 100_000):  # bounded memory
            c = cells[i : i + 100_000]
            d, j = tree.query(volume.centres(c), k=k, workers=-1)
            d, j = d.reshape(len(c), k), j.reshape(len(c), k)
            w = 1.0 / (d**2 + self.voxel**2)
            w /= w.sum(1, keepdims=True)
            t = tangents[j]  # (M, k, 3)
            for e, (a, b) in enumerate(_PAIRS):
                tensors[c[:, 0], c[:, 1], c[:, 2], e] = (w * t[..., a] * t[..., b]).sum(1)
        self.tensors = torch.from_numpy(tensors)

    def _cells(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        size = torch.as_tensor(self.occupied.shape)
        i = torch.round((x.float() - self.origin) / self.voxel).long()
        inside = ((i >= 0) & (i < size)).all(-1)
        return i.clamp(torch.zeros(3, dtype=torch.long), size - 1), inside

    def inside(self, x: torch.Tensor) -> torch.Tensor:
        """``(N,)`` bool: ``x (N, 3)`` lies in an occupied voxel."""
        i, ok = self._cells(x)
        return ok & self.occupied[i[:, 0], i[:, 1], i[:, 2]]

    def tensor(self, x: torch.Tensor) -> torch.Tensor:
        """``(N, 3, 3)`` structure tensors at ``x (N, 3)`` (zero outside the volume)."""
        return self.lookup(x)[0]

    def lookup(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`tensor` and :meth:`inside` of ``x (N, 3)`` in one pass."""
        i, ok = self._cells(x)
        inside = ok & self.occupied[i[:, 0], i[:, 1], i[:, 2]]
        e = self.tensors[i[:, 0], i[:, 1], i[:, 2]] * inside[:, None]
        row0 = torch.stack([e[:, 0], e[:, 3], e[:, 4]], -1)
        row1 = torch.stack([e[:, 3], e[:, 1], e[:, 5]], -1)
        row2 = torch.stack([e[:, 4], e[:, 5], e[:, 2]], -1)
        return torch.stack([row0, row1, row2], 1), inside


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp(min=1e-12)


def grow(field: OrientationField, roots: torch.Tensor, directions: torch.Tensor, *,
         step: float = 0.002, max_length: float = 0.6, turn: float = 0.5,
         patience: int = 3) -> list[np.ndarray]:  # fmt: skip
    """Trace strands from ``roots (N, 3)`` along unit start ``directions (N, 3)``.

    The first three steps turn only ``0.2`` of the way to the field, so a
    strand leaves the scalp the way its root points. Returns N polylines
    ``(L_i, 3)`` float64 (metres, ``L_i >= 2``) of points ``step`` apart,
    ending at most ``max_length`` from the root along the strand.
    """
    if roots.ndim != 2 or roots.shape[-1] != 3 or directions.shape != roots.shape:
        raise ValueError(f"roots and directions must be (N, 3), got {tuple(roots.shape)}, "
                         f"{tuple(directions.shape)}")  # fmt: skip
    if not (step > 0 and max_length > step and 0 <= turn <= 1 and patience >= 1):
        raise ValueError("grow: need step > 0, max_length > step, 0 <= turn <= 1, patience >= 1")
    x, d = roots.float().clone(), _unit(directions.float())
    cap = int(max_length / step)
    path = x[:, None].repeat(1, cap + 1, 1)  # a strand that never moved stays a point
    last = torch.zeros(len(x), dtype=torch.long)  # each strand's last point inside
    outside = torch.zeros(len(x), dtype=torch.long)
    act = torch.arange(len(x))  # the strands still growing
    for k in range(cap + 1):
        t, inside = field.lookup(x[act])  # at point k of the active strands
        last[act[inside]] = k
        outside[act] = torch.where(inside, 0, outside[act] + 1)
        act, t = act[outside[act] < patience], t[outside[act] < patience]
        if k == cap or not len(act):
            break
        da = d[act]
        v = da
        for _ in range(3):  # power iteration from the current direction keeps its sign
            v = _unit(torch.einsum("nij,nj->ni", t, v))
        v = torch.where((t.abs().sum((1, 2)) > 0)[:, None], v, da)
        v = torch.where((v * da).sum(-1, keepdim=True) < 0, -v, v)
        w = turn if k >= 3 else 0.2
        d[act] = _unit((1 - w) * da + w * v)
        x[act] = x[act] + step * d[act]
        path[act, k + 1] = x[act]
    # end at the last point inside the volume (at least the root and one step)
    ends = (last + 1).clamp(min=2).numpy()
    return [p[:n].astype(np.float64) for p, n in zip(path.numpy(), ends, strict=True)]


def _point_weights(p: np.ndarray) -> np.ndarray:
    """``(L,)`` the length (metres) each point of a polyline ``p (L, 3)`` stands for."""
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    return 0.5 * (np.concatenate([seg, [0.0]]) + np.concatenate([[0.0], seg]))


def evidence(strands: list[np.ndarray], lines, tangents: np.ndarray, radius: float = 0.003,
             max_angle: float = 30.0, near: int = 4) -> np.ndarray:  # fmt: skip
    """``(N,)`` millimetres of each polyline ``(L_i, 3)`` the line field confirms
    minus those it contradicts (module docstring).

    Args:
        lines: a ``scipy.spatial.cKDTree`` of the line points; ``tangents`` theirs.
        radius: how near a line point a strand point must be to be seen (metres).
        max_angle: the largest angle (degrees) between agreeing tangents.
        near: line points within ``radius`` looked at per strand point; the
            point agrees when any of them does.
    """
    if not strands:
        return np.zeros(0)
    counts = np.array([len(s) for s in strands])
    if (counts < 2).any():
        raise ValueError("every strand needs >= 2 points")
    pts = np.concatenate(strands)
    tan = np.concatenate([np.gradient(s, axis=0) for s in strands])
    tan /= np.linalg.norm(tan, axis=1, keepdims=True).clip(min=1e-12)
    w = np.concatenate([_point_weights(s) for s in strands]) * 1000
    # a point agrees when any of its `near` nearest line points within radius
    # does (as the metric counts a point right when any truth point is near):
    # one wrong line point beside right ones contradicts nothing
    dist, j = lines.query(pts, k=near, distance_upper_bound=radius, workers=-1)
    found = np.isfinite(dist.reshape(len(pts), -1))
    seen = found.any(1)
    j = np.where(found, j.reshape(len(pts), -1), 0)
    cos = np.abs(np.einsum("pc,pkc->pk", tan, tangents[j]))
    agree = (found & (cos >= np.cos(np.radians(max_angle)))).any(1)
    score = w * (agree.astype(np.float64) - (seen & ~agree))
    return np.add.reduceat(score, np.concatenate([[0], np.cumsum(counts)[:-1]]))


def choose(fitted: list[np.ndarray], grown: list[np.ndarray], lines,
           tangents: np.ndarray) -> np.ndarray:  # fmt: skip
    """``(N,)`` bool: the grown strand replaces the fitted one.

    The fitted strand carries the prior, so it stands unless the line field
    contradicts it (negative :func:`evidence`), and then only a grown strand
    the line field confirms (positive evidence) replaces it: one that stopped
    at once has no evidence and replaces nothing. A grown strand follows the
    line field, so it is confirmed more almost by construction, noise
    included; comparing the two amounts would trade a good prior strand for
    one that hugs the surface (bob: -0.04 F1)."""
    if len(fitted) != len(grown):
        raise ValueError(f"{len(fitted)} fitted strands but {len(grown)} grown")
    return (evidence(grown, lines, tangents) > 0) & (evidence(fitted, lines, tangents) < 0)


def regrow(field: OrientationField, strands: torch.Tensor, lines, tangents: np.ndarray,
           **grow_args) -> tuple[np.ndarray, list[np.ndarray]]:  # fmt: skip
    """:func:`choose` between ``strands (N, L, 3)`` and strands grown from their
    roots, growing only where the line field contradicts a strand.

    A grown strand starts along its strand's first three segments;
    ``grow_args`` go to :func:`grow`. Returns the indices ``(M,)`` of the
    strands to replace and their M grown polylines: the same as
    ``choose(strands, grow(field, ...), ...)`` for every strand.
    """
    if strands.ndim != 3 or strands.shape[1] < 4 or strands.shape[-1] != 3:
        raise ValueError(f"strands must be (N, L >= 4, 3), got {tuple(strands.shape)}")
    fitted = [p.astype(np.float64) for p in strands.numpy()]
    rows = np.flatnonzero(evidence(fitted, lines, tangents) < 0)
    if not len(rows):
        return rows, []
    part = strands[torch.from_numpy(rows)]
    grown = grow(field, part[:, 0], part[:, 3] - part[:, 0], **grow_args)
    confirmed = evidence(grown, lines, tangents) > 0
    return rows[confirmed], [g for g, c in zip(grown, confirmed, strict=True) if c]


def grow_strands(points: np.ndarray, geo, head, *, penetration: bool = True,
                 chunk: int = 20000, progress=None) -> tuple[np.ndarray, dict]:  # fmt: skip
    """Stage 5b: each strand of ``points (N, 100, 3)`` (fit frame, metres)
    that the line field contradicts is replaced by one grown from its root
    through the line field, when the line field confirms that one
    (:func:`recon.geometry.growth.regrow`).

    A grown strand starts along its fitted strand's first three segments and
    is resampled to 100 points; one that enters the head (when ``penetration``)
    is rejected: its fitted strand stays.
    Returns the groom ``(N, 100, 3)`` float32 and a summary for metrics.json.
    """
    from scipy.spatial import cKDTree

    from prior.refine import inside_vertices
    from prior.strands import resample_polylines

    field = geo.orientation_field()
    lines, tangents = cKDTree(geo.points), geo.tangents.astype(np.float64)
    lo, hi = geo.volume.bounds()
    max_length = 2.0 * float(np.linalg.norm(hi - lo))  # no strand is longer inside the hair
    out = np.array(points, dtype=np.float32, copy=True)
    chosen = rejected = 0
    for i in range(0, len(points), chunk):
        part = torch.as_tensor(points[i : i + chunk], dtype=torch.float32)
        rows, new = regrow(field, part, lines, tangents, max_length=max_length)
        if len(rows):
            flat, _ = resample_polylines(np.concatenate(new), np.array([len(g) for g in new]),
                                         100)  # fmt: skip
            new = torch.as_tensor(flat, dtype=torch.float32).reshape(-1, 100, 3)
            keep = torch.ones(len(new), dtype=torch.bool)
            if penetration:  # bending a long grown strand out would swing its tip far away
                keep = ~inside_vertices(new, head).any(1)
            rejected += int((~keep).sum())
            rows = i + rows[keep.numpy()]
            out[rows] = new[keep].numpy()
            chosen += len(rows)
        if progress:
            progress(f"grown {min(i + chunk, len(points))}/{len(points)}, {chosen} chosen")
    summary = {"strands": len(points), "grown": chosen,
               "grown_fraction": round(chosen / max(len(points), 1), 4),
               "rejected_penetrating": rejected}  # fmt: skip
    return out, summary


def grow_guides(geo, roots: torch.Tensor, normals: torch.Tensor,
                min_length: float = 0.02) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """Guides grown through the line field of ``geo`` (a
    :class:`recon.geometry.HairGeometry`, fit frame) from ``roots (T, 3)``
    along the scalp ``normals (T, 3)``.

    Returns ``strands (T, 100, 3)`` float32 (resampled to 100 points; metres)
    and ``present (T,)``: False where a guide stays inside the hair volume
    for less than ``min_length`` metres (a root outside the hair, or hair
    the volume does not reach), as bald.
    """
    from prior.strands import resample_polylines

    if roots.ndim != 2 or roots.shape[-1] != 3 or normals.shape != roots.shape:
        raise ValueError(f"roots and normals must be (T, 3), got {tuple(roots.shape)}, "
                         f"{tuple(normals.shape)}")  # fmt: skip
    field = geo.orientation_field()
    lo, hi = geo.volume.bounds()
    paths = grow(field, roots, normals, max_length=2.0 * float(np.linalg.norm(hi - lo)))
    counts = np.array([len(p) for p in paths])
    flat, _ = resample_polylines(np.concatenate(paths), counts, 100)
    strands = torch.as_tensor(flat, dtype=torch.float32).reshape(-1, 100, 3)
    length = (strands[:, 1:] - strands[:, :-1]).norm(dim=-1).sum(-1)
    return strands, length >= min_length
