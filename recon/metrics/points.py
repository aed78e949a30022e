"""Point-wise 3D metrics against the ground truth: precision, recall, F1, Chamfer distance.

The protocol of Neural Haircut (Sklyarova et al. 2023) and HairGS: strands are
compared point to point, never strand to strand, so strand order, strand count
and where a strand is cut do not matter.

Definitions (``pred`` and ``gt`` in the same frame, metres)
----------------------------------------------------------
Tangent
    Each point's tangent is the undirected unit direction of its strand there:
    central differences ``p[i+1] - p[i-1]``, one-sided at the root and the tip.
    A point whose difference is zero (coincident neighbours) has no tangent and
    never passes an angle test.
Precision at (d mm, a deg)
    The fraction of predicted points that have at least one ground-truth point
    within distance ``d`` (``<=``) whose tangent is within angle ``a`` of theirs,
    undirected: ``|cos| >= cos(a)``.
Recall at (d mm, a deg)
    The same with the roles swapped: the fraction of ground-truth points matched
    by some predicted point.
F1
    ``2 P R / (P + R)``, 0 when both are 0.
Chamfer distance (mm)
    ``0.5 * (mean over pred points of the distance to the nearest gt point
    + mean over gt points of the distance to the nearest pred point)``; plain
    (not squared) Euclidean distances, positions only.

Thresholds are (2 mm, 20 deg), (3 mm, 30 deg) and (4 mm, 40 deg); keys are
``precision_2mm_20deg``, ``recall_2mm_20deg``, ``f1_2mm_20deg``, ... and
``chamfer_mm``.

:func:`scores` is exact (it counts the same matches as the brute-force
:func:`reference_scores`) and fast: one KD-tree per side; the 2 nearest
neighbours of every query point first (they also give the Chamfer distance),
then the 8, 32, 128 and 512 nearest for the points still undecided at some
threshold (their k nearest all lie within it, none in the right direction),
each searching only as far as its widest open threshold, then a ball query for
the very few left. A point leaves at its first match; a point without a tangent
is never searched for. The candidates are gathered in batches of a fixed size
(the ball query's counted first), so memory does not grow with how close the
grooms are or how crowded a neighbourhood is. All thresholds are decided from
the same queries; the points are queried in the trees' spatial order, threads
take chunks of them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from itertools import chain

import numpy as np
from scipy.spatial import cKDTree

from prior import GroomfitError
from prior.strands import Curves, Strands
from recon.executor import available_cores

__all__ = [
    "THRESHOLDS",
    "metric_keys",
    "oriented_scores",
    "point_tangents",
    "reference_scores",
    "scores",
]

THRESHOLDS: tuple[tuple[float, float], ...] = ((2.0, 20.0), (3.0, 30.0), (4.0, 40.0))
"""(distance in mm, angle in degrees) pairs of the protocol."""

_TIERS = (2, 8, 32, 128, 512)
"""Nearest-neighbour counts fetched in turn, each for the points the previous
left open (tuned on dense synthetic and densified grooms with
benchmarks/bench_metrics.py); then a ball query for the few left."""
_CHUNK = 1 << 17
"""Query points per task (a unit of progress)."""
_CANDIDATES = 1 << 19
"""Most candidates (query points x neighbours) gathered at once per task: bounds
the memory of the gathered arrays, however many neighbours a point needs
(~80 MB per thread)."""
_MARGIN = 1e-9
"""Relative slack on every KD-tree radius: the trees only propose candidates. A
candidate is inside a threshold by the tree's distance where that clears the
threshold by more than this, else by the squared distance of :func:`_sq_dist`
(what the reference uses), so rounding inside the tree never decides a point
that lies on a threshold."""


def _tag(d_mm: float, a_deg: float) -> str:
    return f"{d_mm:g}mm_{a_deg:g}deg"


def metric_keys(thresholds: Sequence[tuple[float, float]] = THRESHOLDS) -> list[str]:
    """The result keys, in order: precision, recall, F1 per threshold, then ``chamfer_mm``."""
    keys = [f"{m}_{_tag(d, a)}" for d, a in thresholds for m in ("precision", "recall", "f1")]
    return keys + ["chamfer_mm"]


# --------------------------------------------------------------------------- input


def _as_groom(x, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(P, 3)`` float64 points and ``(N,)`` int64 counts of a groom, validated.

    Accepts :class:`~prior.strands.Curves`, :class:`~prior.strands.Strands`,
    an ``(N, L, 3)`` array or tensor, or a sequence of ``(L_i, 3)`` polylines.
    """
    if isinstance(x, Strands):
        x = x.points
    if hasattr(x, "detach"):  # a torch tensor
        x = x.detach().cpu().numpy()
    if isinstance(x, Curves):
        points = np.asarray(x.points, dtype=np.float64)
        counts = np.asarray(x.counts, dtype=np.int64)
    elif isinstance(x, np.ndarray):
        if x.ndim != 3 or x.shape[-1] != 3:
            raise GroomfitError(f"{name} strands must be (N, L, 3), got {x.shape}")
        points = x.astype(np.float64, copy=False).reshape(-1, 3)
        counts = np.full(x.shape[0], x.shape[1], dtype=np.int64)
    elif isinstance(x, Sequence) and not isinstance(x, str):
        parts = [np.asarray(s, dtype=np.float64) for s in x]
        for i, s in enumerate(parts):
            if s.ndim != 2 or s.shape[1] != 3:
                raise GroomfitError(f"{name} strand {i} must be (L, 3), got {s.shape}")
        points = np.concatenate(parts) if parts else np.zeros((0, 3))
        counts = np.array([len(s) for s in parts], dtype=np.int64)
    else:
        raise GroomfitError(
            f"{name} must be Curves, Strands, an (N, L, 3) array or a list of (L, 3) "
            f"polylines, not {type(x).__name__}"
        )
    if len(counts) == 0 or len(points) == 0:
        raise GroomfitError(f"{name} groom is empty")
    short = np.flatnonzero(counts < 2)
    if len(short):
        raise GroomfitError(
            f"{name} strand {short[0]} has {counts[short[0]]} point(s); "
            "every strand needs at least 2"
        )
    if not np.isfinite(points).all():
        bad = int((~np.isfinite(points).all(axis=1)).sum())
        raise GroomfitError(f"{name} has {bad} non-finite points")
    return points, counts


def point_tangents(points: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Undirected unit tangents of ragged polylines.

    Args:
        points: ``(P, 3)`` vertices, polyline after polyline (metres).
        counts: ``(N,)`` vertices per polyline, each >= 2, summing to P.

    Returns:
        ``(P, 3)`` float64: ``p[i+1] - p[i-1]`` normalised (``p[1] - p[0]`` at
        the root, ``p[-1] - p[-2]`` at the tip); zero where that difference is.
    """
    points = np.asarray(points, dtype=np.float64)
    ends = np.cumsum(np.asarray(counts, dtype=np.int64))
    starts = ends - np.asarray(counts, dtype=np.int64)
    t = np.empty_like(points)
    np.subtract(points[2:], points[:-2], out=t[1:-1])  # no temporary: big grooms
    t[starts] = points[starts + 1] - points[starts]
    t[ends - 1] = points[ends - 1] - points[ends - 2]
    n = np.sqrt(np.einsum("ij,ij->i", t, t))
    t *= np.divide(1.0, n, out=np.zeros_like(n), where=n > 0)[:, None]
    return t


def _sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances along the last axis, in one fixed order of operations
    (the fast path and the reference must round identically)."""
    d = a - b
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


def _abs_cos(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2])


def _limits(thresholds) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radii (m), squared radii and minimum |cos| of the thresholds."""
    th = np.asarray(thresholds, dtype=np.float64).reshape(-1, 2)
    if len(th) == 0 or (th[:, 0] <= 0).any() or (th[:, 1] < 0).any() or (th[:, 1] > 90).any():
        raise GroomfitError("thresholds must be (mm > 0, 0 <= deg <= 90) pairs")
    radius = th[:, 0] / 1000.0
    return radius, radius * radius, np.cos(np.deg2rad(th[:, 1]))


def _summary(
    thresholds, precision: np.ndarray, recall: np.ndarray, chamfer_m: float
) -> dict[str, float]:
    out: dict[str, float] = {}
    for (d, a), p, r in zip(thresholds, precision, recall, strict=True):
        tag = _tag(d, a)
        out[f"precision_{tag}"] = float(p)
        out[f"recall_{tag}"] = float(r)
        out[f"f1_{tag}"] = float(2 * p * r / (p + r)) if p + r > 0 else 0.0
    out["chamfer_mm"] = float(chamfer_m * 1000.0)
    return out


# --------------------------------------------------------------------------- fast path


def _any_row(a: np.ndarray) -> np.ndarray:
    """``a.any(axis=1)`` of an ``(s, k)`` bool array, ~10x faster than it when narrow."""
    if a.shape[1] > 32:
        return a.any(axis=1)
    out = a[:, 0].copy()
    for j in range(1, a.shape[1]):
        out |= a[:, j]
    return out


def _inside(dist, r, exact) -> np.ndarray:
    """``dist <= r`` decided on exact distances: the tree's own distance where it
    is clear by far more than rounding, ``exact(rows, cols)`` (squared) where not."""
    out = dist <= r * (1.0 - _MARGIN)
    unsure = (dist <= r * (1.0 + _MARGIN)) & ~out
    if unsure.any():
        rows, cols = np.nonzero(unsure)
        out[rows, cols] = exact(rows, cols) <= r * r
    return out


def _match(
    points: np.ndarray,
    tangents: np.ndarray,
    order: np.ndarray | None,
    tree: cKDTree,
    tref: np.ndarray,
    thresholds,
    workers: int,
    progress=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Which query points are matched, and their nearest distance.

    Args:
        points, tangents: ``(n, 3)`` query points and their tangents.
        order: ``(n',)`` indices of the query points to score, in a spatially
            coherent order (it makes the tree queries about twice as fast as
            strand order), or None: all of them, in the order they are.
        tree, tref: KD-tree over the ``(m, 3)`` reference points and their
            ``(m, 3)`` tangents.
        progress: called with the number of query points just scored, after
            each chunk of them (in the calling thread), or None.

    Returns:
        ``(T, n')`` bool, True where a query point has a reference point within
        threshold t's distance and angle; ``(n',)`` distance (m) to its nearest
        reference point.
    """
    radius, _, cmin = _limits(thresholds)
    reach = radius * (1.0 + _MARGIN)  # tree radii: candidates only, decided exactly
    bound = float(reach.max())
    ref = tree.data
    m = len(ref)
    nt = len(radius)
    n = len(points) if order is None else len(order)
    hit = np.zeros((nt, n), dtype=bool)
    nearest = np.empty(n)

    def test(q, tq, dist, idx, open_):
        """Test candidates ``idx (s, k)`` (``m`` = none) of query points ``q (s, 3)``,
        for the thresholds ``open_ (s, T)``; returns hits and which stay open."""
        cos = _abs_cos(tq[:, None], tref[np.minimum(idx, m - 1)])

        def exact(rows, cols):
            return _sq_dist(q[rows], ref[idx[rows, cols]])

        ok = np.zeros_like(open_)
        still = np.zeros_like(open_)
        # The k-th neighbour: more may lie beyond it, unless k is all there are.
        more = dist[:, -1] if dist.shape[1] < m else np.full(len(q), np.inf)
        for t in range(nt):
            ok[:, t] = open_[:, t] & _any_row(_inside(dist, radius[t], exact) & (cos >= cmin[t]))
            still[:, t] = open_[:, t] & ~ok[:, t] & (more <= reach[t])
        return ok, still

    def knn(q, k, upper=bound):
        dist, idx = tree.query(q, k=k, distance_upper_bound=upper)
        return (dist[:, None], idx[:, None]) if k == 1 else (dist, idx)

    def chunk(s: int) -> int:
        cut = slice(s, s + _CHUNK)
        sel = cut if order is None else order[cut]
        q, tq = points[sel], tangents[sel]
        # The first tier settles most points and gives the Chamfer distance.
        dist, idx = knn(q, min(_TIERS[0], m))
        nearest[cut] = dist[:, 0]
        # A point without a tangent never matches: nothing to look for.
        open_ = np.repeat(tq.any(axis=1)[:, None], nt, axis=1)
        ok, still = test(q, tq, dist, idx, open_)
        rows = np.flatnonzero(_any_row(still))
        # Then more neighbours, only for the points still open at some threshold
        # (their k nearest all lie within it, none in the right direction), each
        # searching only as far as its widest open threshold, in batches of at
        # most _CANDIDATES candidates; a point leaves at its first match.
        for k in _TIERS[1:]:
            if not len(rows) or k > m:
                break
            step = max(1, _CANDIDATES // k)
            widest = np.where(still[rows], reach, 0.0).max(axis=1)
            keep = []
            for upper in np.unique(widest):
                same = rows[widest == upper]
                for b in range(0, len(same), step):
                    r = same[b : b + step]
                    dist, idx = knn(q[r], k, float(upper))
                    ok_r, still[r] = test(q[r], tq[r], dist, idx, still[r])
                    ok[r] |= ok_r
                    keep.append(r[_any_row(still[r])])
            rows = np.concatenate(keep)
        # Then every point within the radius, for the few points still open.
        if len(rows):
            ok[rows] |= _ball(q[rows], tq[rows], still[rows], tree, tref, radius, cmin)
        hit[:, cut] = ok.T
        return len(q)

    # Chunks run in threads: the tree queries and most numpy work release the GIL.
    with ThreadPoolExecutor(workers) as pool:
        for done in pool.map(chunk, range(0, n, _CHUNK)):
            if progress is not None:
                progress(done)
    far = np.flatnonzero(~np.isfinite(nearest))
    if len(far):  # nothing within the largest threshold: an unbounded nearest query
        far_pts = points[far] if order is None else points[order[far]]
        nearest[far] = tree.query(far_pts, k=1, workers=workers)[0]
    return hit, nearest


def _ball(q, tq, open_, tree, tref, radius, cmin) -> np.ndarray:
    """``(s, T)`` hits of query points ``q (s, 3)`` at their open thresholds
    ``open_ (s, T)``, from every reference point within the widest open radius.

    The points are counted first and taken in batches of at most
    :data:`_CANDIDATES` (a point with more alone): near the roots of a dense
    groom a 4 mm ball holds ~10^4 points, and query_ball_point returns them as
    Python lists (batches of a fixed 1024 queries could hold 10^7 of them)."""
    ref = tree.data
    r2 = radius * radius
    ok = np.zeros_like(open_)
    rad = np.where(open_, radius[None, :] * (1.0 + _MARGIN), 0.0).max(axis=1)
    ends = np.cumsum(tree.query_ball_point(q, rad, return_length=True))
    b = 0
    while b < len(q):
        done = ends[b - 1] if b else 0
        e = max(b + 1, int(np.searchsorted(ends, done + _CANDIDATES, side="right")))
        lists = tree.query_ball_point(q[b:e], rad[b:e], return_sorted=False)
        lens = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
        cand = np.fromiter(chain.from_iterable(lists), dtype=np.int64, count=int(lens.sum()))
        del lists
        owner = np.repeat(np.arange(b, e), lens)
        d2 = _sq_dist(q[owner], ref[cand])
        cos = _abs_cos(tq[owner], tref[cand])
        for t in range(len(radius)):
            good = (d2 <= r2[t]) & (cos >= cmin[t]) & open_[owner, t]
            ok[np.unique(owner[good]), t] = True
        b = e
    return ok


def _workers(workers: int) -> int:
    if workers == -1:
        return available_cores()
    if int(workers) != workers or workers < 1:
        raise GroomfitError(f"workers must be -1 or a positive integer, not {workers!r}")
    return int(workers)


def _coherent(points: np.ndarray) -> tuple[cKDTree, np.ndarray]:
    """A KD-tree over the points and a spatially coherent order to query them in
    (the tree's leaf order). The points are not copied into that order: on two
    150K-strand grooms the copies cost 0.7 GB for a few per cent of speed."""
    # Unbalanced, uncompacted trees build ~1.6x faster and query as fast. Their
    # leaf order is also the order of the Chamfer sums and of --max-points
    # subsets: another leaf size would change the last bits and the estimates.
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    return tree, tree.indices


def _subset(order: np.ndarray, max_points: int | None, rng: np.random.Generator):
    """``order``, or a seeded subset of ``max_points`` of it (in its order)."""
    if max_points is None or len(order) <= max_points:
        return order
    return order[np.sort(rng.choice(len(order), size=max_points, replace=False))]


def scores(
    pred,
    gt,
    *,
    thresholds: Sequence[tuple[float, float]] = THRESHOLDS,
    max_points: int | None = None,
    seed: int = 0,
    workers: int = -1,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, float]:
    """Point-wise precision/recall/F1 and Chamfer distance of a reconstruction.

    Args:
        pred: the reconstructed groom: :class:`~prior.strands.Curves`,
            :class:`~prior.strands.Strands`, an ``(N, L, 3)`` array (numpy or
            torch) or a sequence of ``(L_i, 3)`` polylines; metres, every strand
            with >= 2 points.
        gt: the ground-truth groom, same kinds, same frame.
        thresholds: (mm, degrees) pairs; default :data:`THRESHOLDS`.
        max_points: when given, at most this many query points per direction
            (drawn without replacement, seeded by ``seed``) are scored; the
            other side is always searched in full, so the result is an unbiased
            estimate. Default: every point (exact).
        seed: seed of that subsampling.
        workers: threads for the neighbour queries (-1: every usable core).
        progress: called as ``progress(done, total)`` from the calling thread
            after each chunk of query points: how many of the ``total`` query
            points of both directions are scored so far (for a progress bar).

    Returns:
        ``{"precision_2mm_20deg": ..., "recall_2mm_20deg": ..., "f1_2mm_20deg":
        ..., (same for the other thresholds), "chamfer_mm": ...}`` (floats;
        precision/recall/F1 in [0, 1], Chamfer in millimetres), in the order of
        :func:`metric_keys`. See the module docstring for the definitions.
    """
    p_pts, p_cnt = _as_groom(pred, "pred")
    g_pts, g_cnt = _as_groom(gt, "gt")
    return _scores_of(
        p_pts, point_tangents(p_pts, p_cnt), g_pts, point_tangents(g_pts, g_cnt),
        thresholds, max_points, seed, workers, progress,
    )  # fmt: skip


def _as_oriented(points, tangents, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(P, 3)`` float64 points and unit tangents of an oriented point set, validated."""
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(tangents, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or t.shape != p.shape:
        raise GroomfitError(f"{name} points and tangents must be (P, 3), got {p.shape}, {t.shape}")
    if not len(p):
        raise GroomfitError(f"{name} point set is empty")
    if not (np.isfinite(p).all() and np.isfinite(t).all()):
        raise GroomfitError(f"{name} has non-finite points or tangents")
    n = np.sqrt(np.einsum("ij,ij->i", t, t))
    return p, t * np.divide(1.0, n, out=np.zeros_like(n), where=n > 0)[:, None]


def oriented_scores(
    pred_points,
    pred_tangents,
    gt_points,
    gt_tangents,
    *,
    thresholds: Sequence[tuple[float, float]] = THRESHOLDS,
    max_points: int | None = None,
    seed: int = 0,
    workers: int = -1,
) -> dict[str, float]:
    """:func:`scores` of oriented point sets (e.g. a 3D line field, LPMVS output).

    Args:
        pred_points, pred_tangents: ``(P, 3)`` points (metres) and their
            undirected tangents (normalised here; a zero tangent never matches).
        gt_points, gt_tangents: ``(G, 3)`` the same for the ground truth
            (e.g. a groom's points and :func:`point_tangents`).
        thresholds, max_points, seed, workers: as for :func:`scores`.

    Returns:
        the keys of :func:`metric_keys`, defined as for :func:`scores`.
    """
    p_pts, p_tan = _as_oriented(pred_points, pred_tangents, "pred")
    g_pts, g_tan = _as_oriented(gt_points, gt_tangents, "gt")
    return _scores_of(p_pts, p_tan, g_pts, g_tan, thresholds, max_points, seed, workers)


def _scores_of(p_pts, p_tan, g_pts, g_tan, thresholds, max_points, seed, workers, progress=None):
    """The matching of :func:`scores` on validated points and unit tangents."""
    if max_points is not None and (int(max_points) != max_points or max_points < 1):
        raise GroomfitError(f"max_points must be a positive integer, not {max_points!r}")
    _limits(thresholds)
    workers = _workers(workers)
    # Matching is by position only, so both sides may be queried in any order.
    p_tree, p_ord = _coherent(p_pts)
    g_tree, g_ord = _coherent(g_pts)
    rng = np.random.default_rng(seed)
    p_ord = _subset(p_ord, max_points, rng)
    g_ord = _subset(g_ord, max_points, rng)
    total, done = len(p_ord) + len(g_ord), 0

    def step(n: int) -> None:
        nonlocal done
        done += n
        progress(done, total)

    tick = None if progress is None else step
    # Each direction is reduced to its means at once: its arrays go before the next.
    rates, near = [], []
    for q_pts, q_tan, q_ord, tree, tref in ((p_pts, p_tan, p_ord, g_tree, g_tan),
                                            (g_pts, g_tan, g_ord, p_tree, p_tan)):  # fmt: skip
        hit, nearest = _match(q_pts, q_tan, q_ord, tree, tref, thresholds, workers, tick)
        rates.append(hit.mean(axis=1))
        near.append(nearest.mean())
        del hit, nearest
    return _summary(thresholds, rates[0], rates[1], 0.5 * (near[0] + near[1]))


# --------------------------------------------------------------------------- reference


def reference_scores(
    pred, gt, *, thresholds: Sequence[tuple[float, float]] = THRESHOLDS
) -> dict[str, float]:
    """Brute-force :func:`scores` (every pair of points), for tests on small grooms.

    Same inputs and result as :func:`scores` without subsampling; memory and
    time grow as ``P_pred * P_gt``. It shares :func:`point_tangents` with
    :func:`scores` (tangents at exactly a threshold angle, e.g. on quantised
    grids, would otherwise depend on the last bit of the normalisation).
    """
    p_pts, p_cnt = _as_groom(pred, "pred")
    g_pts, g_cnt = _as_groom(gt, "gt")
    _, r2, cmin = _limits(thresholds)
    p_tan, g_tan = point_tangents(p_pts, p_cnt), point_tangents(g_pts, g_cnt)

    def one_way(q, tq, r, tr):
        matched = np.zeros((len(r2), len(q)), dtype=bool)
        nearest = np.empty(len(q))
        block = max(1, (1 << 22) // len(r))
        for s in range(0, len(q), block):
            d2 = _sq_dist(q[s : s + block, None], r[None])  # (b, m)
            cos = _abs_cos(tq[s : s + block, None], tr[None])
            nearest[s : s + block] = np.sqrt(d2.min(axis=1))
            for t in range(len(r2)):
                matched[t, s : s + block] = ((d2 <= r2[t]) & (cos >= cmin[t])).any(axis=1)
        return matched, nearest

    hit_p, near_p = one_way(p_pts, p_tan, g_pts, g_tan)
    hit_g, near_g = one_way(g_pts, g_tan, p_pts, p_tan)
    chamfer = 0.5 * (near_p.mean() + near_g.mean())
    return _summary(thresholds, hit_p.mean(axis=1), hit_g.mean(axis=1), chamfer)
