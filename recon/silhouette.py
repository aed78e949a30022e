"""Stage 5c: the hair masks' say on every dense strand.

A strand of the groom must lie inside the hair silhouette wherever a view sees
it. The dense fit (stage 5) moves the groom as a smooth field (48 x 64 scalp
texels, 6 knots along the strand), so a strand that densification put in a gap
between the hairs the photos show (sparse hair with the scalp visible between
the strands, a wisp, a flyaway) is moved by nothing: its neighbours pull the
field the other way. This stage gives each strand its own freedom, then drops
what the masks still reject:

* :func:`fit_to_masks`: each strand some masks disagree with gets offsets at
  ``knots`` points along it (the root fixed, linear between knots, as the
  dense field's knots), fitted by Adam to the distance of its points outside
  the masks of the views that see them (Huber at 2 px of 512, the outside
  loss's scale) and to the views' orientation fields, kept out of the head.
  A strand inside every mask is not fitted and does not move, so the stage
  changes hair the photos already agree with by nothing.
* :func:`carved_fraction` and :func:`carve_strands`: a strand more than half of
  whose points more than one view still puts outside its mask is dropped (the
  hair volume's tolerance of one wrong mask).

In both, a view whose mask the others reject (trust below 1/2,
:func:`voting_views`) has no say. :class:`MaskViews` measures points against
every view's mask at once (:func:`recon.project.project_views`) and reads any
view's orientation field at any point (:meth:`MaskViews.field_at`), so the
fit's cost (:func:`mask_cost`) reads the fields only at the segments in a
view's front layer (:func:`front_segments`).
:func:`outside_fraction` measures the same distance for the guides stage 3
prunes (:func:`recon.stages.prune_outside`).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from recon.dense_fit import knot_weights
from recon.losses import huber, orientation_error, penetration_loss
from recon.project import ViewMaps, project_views, sample_maps, sample_views, visibility

__all__ = [
    "MaskViews", "carve_strands", "carved_fraction", "fit_to_masks", "front_segments",
    "mask_cost", "outside_fraction", "voting_views",
]  # fmt: skip

# a view below this trust (recon.losses.robust_weights of its mask's disagreement:
# three times the median) is one whose mask the others reject
MIN_TRUST = 0.5
# pixels (of 512) a point may lie outside a mask: the outside loss's Huber scale
OUTSIDE_PX = 2.0


class MaskViews:
    """The hair masks of some views, for measuring points against all at once.

    Args:
        views: the :class:`recon.project.ViewMaps` (at least one).
    """

    def __init__(self, views: list[ViewMaps]) -> None:
        if not views:
            raise ValueError("MaskViews needs at least one view")
        self.views = list(views)
        self.cameras = [v.camera for v in self.views]
        self.px = [512.0 / max(v.size) for v in self.views]  # pixels of 512 per pixel
        # the distance (pixels of 512) and its Huber penalty, each (V, 1, H, W) for one
        # grid_sample over all views; views of other sizes sample one by one
        distance = [v.outside[None] * px for v, px in zip(self.views, self.px, strict=True)]
        penalty = [huber(d, OUTSIDE_PX) for d in distance]
        same = len({v.size for v in self.views}) == 1
        self.distance_maps = torch.stack(distance) if same else distance
        self.penalty_maps = torch.stack(penalty) if same else penalty
        # the orientation fields [w, w cos 2θ, w sin 2θ] (recon.project.orientation_field)
        # one above the other in one (1, 3, sum H, max W) atlas, so that one grid_sample
        # reads any view at any point: the fit reads them only at its front-layer segments
        heights = [v.size[0] for v in self.views]
        self._field_rows = torch.tensor(np.cumsum([0, *heights[:-1]]), dtype=torch.float32)
        self._field_limits = torch.tensor([[v.size[1] - 1, v.size[0] - 1] for v in self.views],
                                          dtype=torch.float32)  # fmt: skip
        width = max(v.size[1] for v in self.views)
        self.field_atlas = torch.cat(
            [torch.nn.functional.pad(v.field, (0, width - v.size[1])) for v in self.views], dim=1
        )[None]

    def __len__(self) -> int:
        return len(self.views)

    def distance(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """For ``pts (P, 3)`` (fitting frame): ``uv (V, P, 2)``, depth ``(V, P)``
        and each view's distance to its hair mask ``(V, P)`` in pixels of 512
        (0 inside)."""
        uv, z = project_views(pts, self.cameras)
        return uv, z, self._sample(self.distance_maps, uv)

    def penalty(
        self, pts: torch.Tensor, field: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """For ``pts (P, 3)`` (fitting frame): ``(V, P)`` the Huber penalty
        (:func:`recon.losses.huber` at ``OUTSIDE_PX``) of each view's mask
        distance, read bilinearly from a map of the penalty, ``uv (V, P, 2)``
        and (with ``field``) ``(V, P, 3)`` each view's orientation field
        there; differentiable in ``pts``."""
        uv = project_views(pts, self.cameras)[0]
        at = None
        if field:
            v, p = uv.shape[:2]
            view = torch.arange(v).repeat_interleave(p)
            at = self.field_at(view, uv.reshape(-1, 2)).reshape(v, p, 3)
        return self._sample(self.penalty_maps, uv), uv, at

    def field_at(self, view: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
        """``(K, 3)`` the orientation field of view ``view[k]`` (``(K,)``
        long) at pixel ``uv[k]`` (``(K, 2)``), bilinear, clamped at the
        image's border (``sample_maps``' values); differentiable in ``uv``."""
        if view.ndim != 1 or uv.shape != (len(view), 2):
            raise ValueError(f"view must be (K,) and uv (K, 2), got {tuple(view.shape)}, "
                             f"{tuple(uv.shape)}")  # fmt: skip
        limits = self._field_limits.to(uv)[view]
        u = torch.minimum(uv[:, 0].clamp_min(0.0), limits[:, 0])
        row = torch.minimum(uv[:, 1].clamp_min(0.0), limits[:, 1]) + self._field_rows.to(uv)[view]
        _, _, h, w = self.field_atlas.shape
        grid = torch.stack([u * (2.0 / max(w - 1, 1)), row * (2.0 / max(h - 1, 1))], 1) - 1.0
        out = torch.nn.functional.grid_sample(
            self.field_atlas.to(uv.dtype), grid[None, None], mode="bilinear",
            padding_mode="border", align_corners=True,
        )  # fmt: skip
        return out[0, :, 0].T

    @staticmethod
    def _sample(maps, uv: torch.Tensor) -> torch.Tensor:
        """``(V, P)`` one-channel ``maps`` (stacked, or a list of views of other sizes) at ``uv``."""
        if isinstance(maps, torch.Tensor):
            return sample_views(maps, uv)[..., 0]
        return torch.stack([sample_maps(m, uv[i])[:, 0] for i, m in enumerate(maps)])

    @torch.no_grad()
    def seen(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """For ``pts (P, 3)``: ``(V, P)`` whether each view sees each point (in
        the image, not hidden by the head), whether it is in the front layer
        of these points (:func:`recon.project.visibility`: what a photo's
        orientation shows) and its distance to the mask."""
        uv, z, d = self.distance(pts)
        both = [visibility(uv[i], z[i], v.head_depth) for i, v in enumerate(self.views)]
        return torch.stack([u for u, _ in both]), torch.stack([f for _, f in both]), d


def voting_views(objective) -> list[ViewMaps]:
    """The views of ``objective`` (a :class:`recon.objective.Objective`) whose
    masks have a say: all but those the others reject (``view_trust`` below
    1/2)."""
    trust = objective.view_trust
    return [
        v for i, v in enumerate(objective.views) if trust is None or float(trust[i]) >= MIN_TRUST
    ]


@torch.no_grad()
def carved_fraction(
    strands: torch.Tensor, objective, k: int = 1, delta: float = OUTSIDE_PX, chunk: int = 8192
) -> torch.Tensor:
    """``(N,)`` the fraction of each strand's points that the masks carve away.

    A point (every ``objective.index``-th of a strand) is carved when more
    than ``k`` of the voting views (:func:`voting_views`) that see it put it
    more than ``delta`` pixels (of 512) outside their hair mask: the rule of
    the hair volume (:class:`recon.geometry.GeometryConfig`'s ``k``: a wrong
    mask must not carve real hair). The fraction is over the points at least
    one voting view sees (0 for a strand no view sees).

    Args:
        strands: ``(N, 100, 3)`` template frame.
        objective: the fit's :class:`recon.objective.Objective` (its views,
            trusts, scale and point index).
    """
    views = voting_views(objective)
    if not views:
        return torch.zeros(len(strands))
    masks = MaskViews(views)
    out = []
    for lo in range(0, len(strands), chunk):
        pts = strands[lo : lo + chunk][:, objective.index].to(objective.scale) * objective.scale
        n, m, _ = pts.shape
        unocc, _, d = masks.seen(pts.reshape(-1, 3))
        outside = ((d > delta) & unocc).sum(0).reshape(n, m)
        seen = unocc.any(0).reshape(n, m)
        carved = (outside > k) & seen
        out.append(carved.float().sum(1) / seen.float().sum(1).clamp_min(1.0))
    return torch.cat(out) if out else torch.zeros(0)


@torch.no_grad()
def outside_fraction(guides: torch.Tensor, objective) -> torch.Tensor:
    """``(T,)`` fraction of each guide's unoccluded samples (over all views)
    that lie more than 3 px (of 512) outside the hair mask."""
    pts = guides[:, objective.index] * objective.scale
    n, m, _ = pts.shape
    unocc, _, d = MaskViews(objective.views).seen(pts.reshape(-1, 3))
    out = ((d > 3.0) & unocc).float().sum(0).reshape(n, m).sum(1)
    seen = unocc.float().sum(0).reshape(n, m).sum(1)
    return torch.where(seen > 0, out / seen.clamp_min(1), torch.zeros_like(out))


def mask_cost(pts: torch.Tensor, masks: MaskViews, seen: torch.Tensor,
               segments: torch.Tensor | None, orientation: float) -> torch.Tensor:  # fmt: skip
    """``(n,)`` per strand of ``pts (n, m, 3)`` (fitting frame): the mean over
    its points and the views of the Huber distance outside the masks (each
    view counting the points ``seen (V, n, m)`` says it sees), plus
    ``orientation`` times the mean over its ``m - 1`` segments and the views
    of the orientation error (:func:`recon.losses.orientation_error`,
    ``w sin²``) of the segments ``segments (3, K)`` lists as ``(view,
    strand, first point)``: those in the view's front layer, whose error is
    taken against the view's field averaged at their two ends. Listing
    them (14 % of all segments and views on sintel) instead of masking
    every segment in every view cuts a fit step's time by 40 % there."""
    n, m, _ = pts.shape
    v = len(masks)
    penalty, uv, _ = masks.penalty(pts.reshape(-1, 3), field=False)
    cost = (penalty.reshape(v, n, m) * seen).sum(0).mean(1) / v
    if orientation <= 0 or segments is None or not segments.shape[1]:
        return cost
    view, strand, first = segments
    uv = uv.reshape(v, n, m, 2)
    a, b = uv[view, strand, first], uv[view, strand, first + 1]
    field = masks.field_at(torch.cat([view, view]), torch.cat([a, b]))
    k = len(view)
    error = orientation_error(b - a, 0.5 * (field[:k] + field[k:]))
    per_strand = torch.zeros(n, dtype=pts.dtype).index_add(0, strand, error)
    return cost + orientation * per_strand / ((m - 1) * v)


def front_segments(front: torch.Tensor) -> torch.Tensor:
    """``(3, K)`` ``(view, strand, first point)`` of the segments whose two
    ends ``front (V, n, m)`` puts in a view's front layer."""
    return torch.nonzero(front[:, :, 1:] & front[:, :, :-1]).T


def fit_to_masks(
    points: np.ndarray, objective, *, steps: int = 30, lr: float = 0.1, knots: int = 6,
    groups: int = 2, chunk: int = 8192, progress=None,
) -> tuple[np.ndarray, dict]:  # fmt: skip
    """Stage 5c, first half: move each strand of ``points (N, 100, 3)``
    (template frame, metres) that the masks carve at all
    (:func:`carved_fraction` > 0) into the hair masks on its own.

    Per strand, ``(knots, 3)`` offsets (point 0, the root, never moves; linear
    between knots, :func:`recon.dense_fit.knot_weights`) minimise the mean
    Huber distance (pixels of 512) of its points outside the voting views'
    masks, plus the mean orientation error (``w sin²``) of its segments in
    each view's front layer against the view's orientation field, weighted
    against the distance as the fit weighs them (``orientation_weight /
    outside_weight`` of ``objective.cfg``, 5 by default: a segment 30
    degrees off at full confidence costs as much as a point 2.25 px
    outside, a Huber penalty of 1.25), plus the head penetration term
    (:func:`recon.losses.penetration_loss` at ``penetration_weight``; none
    without ``objective.sdf``), by ``steps`` Adam steps of ``lr`` cm with a
    cosine decay to 0. Which points a view sees, and which are in its front
    layer (of the strands fitted together, ``chunk`` at a time), is fixed at
    the start. A strand the fit leaves with a vertex inside the head keeps
    its place.

    The objective's points along a strand are split into ``groups``
    interleaved groups and each step fits one group in turn (every
    ``groups``-th point, from the step's number modulo ``groups``): each step
    costs a ``groups``-th as much, and every point has its say every
    ``groups`` steps (on the bench's sintel, two groups halve the time and
    change F1 by 0.003; a fixed half of the points costs 0.015).

    Returns the groom ``(N, 100, 3)`` float32 and a summary for metrics.json
    (the strands fitted, those put back, the displacement's quantiles in mm).
    """
    from prior.refine import inside_vertices

    if steps < 1 or groups < 1:
        raise ValueError(f"steps and groups must be >= 1, got {steps} and {groups}")
    t0 = time.perf_counter()
    strands = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
    views, sdf = voting_views(objective), objective.sdf
    chosen = torch.nonzero(carved_fraction(strands, objective) > 0).squeeze(1)
    masks = MaskViews(views) if views else None
    cfg = objective.cfg  # the orientation term against the outside one, as in the fit
    orientation = cfg.orientation_weight / cfg.outside_weight if cfg.outside_weight > 0 else 0.0
    weights = knot_weights(strands.shape[1], knots)  # (100, K)
    sampled = weights[objective.index]
    out = strands.clone()
    moved = []
    reverted = 0
    for lo in range(0, len(chosen), chunk):
        rows = chosen[lo : lo + chunk]
        base = strands[rows]
        start = base[:, objective.index]
        # which views see a point: fixed while it moves (mm to a cm)
        seen, front, _ = masks.seen((start * objective.scale).reshape(-1, 3))
        seen = seen.float().reshape(len(masks), len(rows), -1)
        front = front.reshape(seen.shape)
        split = [(start[:, g::groups], sampled[g::groups], seen[:, :, g::groups],
                  front_segments(front[:, :, g::groups]) if orientation > 0 else None)
                 for g in range(groups)]  # fmt: skip
        offset = torch.zeros(len(rows), knots, 3, requires_grad=True)
        opt = torch.optim.Adam([offset], lr=lr * 0.01)
        decay = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
        for step in range(steps):
            at, weights_at, seen_at, segments = split[step % groups]
            pts = at + torch.einsum("mk,nkc->nmc", weights_at, offset)
            loss = mask_cost(pts * objective.scale, masks, seen_at, segments, orientation).sum()
            if sdf is not None:  # the mean over all points times n: per strand, its own mean
                pen = penetration_loss(sdf(pts[:, 1:].reshape(-1, 3))) * len(rows)
                loss = loss + objective.cfg.penetration_weight * pen
            opt.zero_grad()
            loss.backward()
            opt.step()
            decay.step()
        with torch.no_grad():
            new = base + torch.einsum("lk,nkc->nlc", weights, offset)
            if sdf is not None:
                back = inside_vertices(new, sdf).any(1) & ~inside_vertices(base, sdf).any(1)
                new[back] = base[back]
                reverted += int(back.sum())
            out[rows] = new
            moved.append((new - base).norm(dim=-1).amax(1))
        if progress is not None:
            progress(
                f"{min(lo + chunk, len(chosen))} of {len(chosen)} strands fitted into the masks"
            )
    moved = torch.cat(moved) * 1e3 if moved else torch.zeros(0)

    def quantile(q: float) -> float:
        return round(float(moved.quantile(q)), 2) if len(moved) else 0.0

    summary = {
        "strands": len(strands), "fitted": len(chosen), "put_back": reverted, "steps": steps,
        "groups": groups,
        "moved_mm": {"median": quantile(0.5), "90%": quantile(0.9)},
        "seconds": round(time.perf_counter() - t0, 3),
    }  # fmt: skip
    return out.numpy(), summary


def carve_strands(points: np.ndarray, objective, threshold: float,
                  k: int | None = None) -> tuple[np.ndarray, dict]:  # fmt: skip
    """Stage 5c, second half: ``points (N, 100, 3)`` (template frame) without
    the strands more than ``threshold`` of whose points the hair masks carve
    away (:func:`carved_fraction`, tolerating ``k`` wrong masks: by default
    the hair volume's, :class:`recon.geometry.GeometryConfig`).

    A dense groom spread between sparse strands, or a strand standing off the
    hair, does not lie inside the masks. Never drops every strand (the
    summary's ``every_strand_carved`` says when the masks would). Returns the
    kept strands and a summary for metrics.json."""
    from recon.geometry import GeometryConfig

    k = GeometryConfig().k if k is None else k
    frac = carved_fraction(torch.from_numpy(np.ascontiguousarray(points)), objective, k).numpy()
    drop = frac > threshold
    every = bool(len(drop)) and bool(drop.all())
    if every:
        drop[:] = False
    summary = {"strands": len(points), "dropped": int(drop.sum()),
               "dropped_fraction": round(float(drop.mean()) if len(drop) else 0.0, 4),
               "threshold": threshold, "k": k, "every_strand_carved": every}  # fmt: skip
    return points[~drop], summary
