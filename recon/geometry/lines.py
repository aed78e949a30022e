"""A 3D line field on the outer hair surface, from the 2D orientation maps.

A strand seen at pixel ``uv`` with undirected image angle θ lies in the plane
through the camera centre that holds the image line through ``uv`` along θ.
Seen by several views at one 3D point, the strand's tangent lies in every such
plane: it is the direction closest to all of them, the smallest eigenvector of
``sum_j w_j n_j n_j^T`` (plane normals ``n_j``, orientation confidences
``w_j``). Views that disagree (a wrong orientation, another strand in front,
a wrong mask) are rejected: hypotheses ``n_0 x n_j`` anchored on the view the
point comes from (column 0) are scored by their robust support
``sum_j w_j max(0, 1 - (n_j . t)^2 / tau^2)`` (``tau`` the sine of the largest
accepted angle to a plane), the best one's inliers are refitted by least squares.

The hull is fatter than the hair, so the depth of each surface pixel is searched
along its ray, from just before the hull's surface to ``depth_range`` behind it.
The depth whose image patches agree best with the neighbouring views wins
(photo-consistency, :mod:`recon.geometry.photo`), or, for captures whose photos
cannot be compared (lighting that changes between views), the depth whose
orientations agree best across the views (largest support) -- LPMVS's
line-based consistency, evaluated on a short stretch of each ray instead of a
full plane sweep. On rendered hair the photo cue puts about twice as many points
within 3 mm of a strand as the orientation cue (``benchmarks/GEOMETRY.md``).

Frame: the fit's (template head frame, metres); cameras pinhole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from prior import GroomfitError
from recon.camera import Camera
from recon.distortion import project
from recon.geometry.photo import PhotoView, photo_scores
from recon.geometry.volume import ViewData

__all__ = [
    "LineViews",
    "RaySearch",
    "fit_tangents",
    "fuse",
    "line_points",
    "plane_normals",
    "support",
]


@dataclass
class LineViews:
    """One view's maps for the line field.

    Attributes:
        data: its :class:`recon.geometry.volume.ViewData` (camera, mask, head depth).
        theta: ``(H, W)`` float32 orientation (radians, [0, π), NaN unmeasured).
        conf: ``(H, W)`` float32 confidence in [0, 1] (0 where θ is NaN or off the mask).
        hull_depth: ``(H, W)`` float32 depth of the hair volume's first surface (inf: none).
    """

    data: ViewData
    theta: np.ndarray
    conf: np.ndarray
    hull_depth: np.ndarray

    @staticmethod
    def build(data: ViewData, theta, conf, hull_depth) -> LineViews:
        theta = np.asarray(theta, np.float32)
        ok = np.isfinite(theta) & data.mask
        conf = np.where(ok, np.clip(np.nan_to_num(np.asarray(conf, np.float32)), 0, 1), 0)
        return LineViews(data, np.where(ok, theta, 0).astype(np.float32),
                         conf.astype(np.float32), np.asarray(hull_depth, np.float32))  # fmt: skip


def plane_normals(camera: Camera, uv: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
    """Unit normals ``(..., 3)`` (world frame) of the planes through the camera
    centre that hold the image lines through ``uv (..., 2)`` at angles ``theta (...)``
    (pinhole camera)."""
    kinv = torch.as_tensor(np.linalg.inv(camera.K), dtype=uv.dtype)
    rot = torch.as_tensor(camera.R, dtype=uv.dtype)
    one = torch.ones_like(uv[..., :1])
    p1 = torch.cat([uv, one], -1)
    p2 = torch.cat([uv + torch.stack([torch.cos(theta), torch.sin(theta)], -1), one], -1)
    n_cam = torch.linalg.cross(p1 @ kinv.T, p2 @ kinv.T)
    n = n_cam @ rot  # = R^T n_cam: camera -> world
    return n / n.norm(dim=-1, keepdim=True).clamp(min=1e-12)


def _hypotheses(normals: torch.Tensor) -> torch.Tensor:
    """``(..., V, 3)`` unit directions ``n_0 x n_j`` (row 0: zero)."""
    t = torch.linalg.cross(normals[..., :1, :].expand_as(normals), normals)
    return t / t.norm(dim=-1, keepdim=True).clamp(min=1e-9)


def _support(normals, weights, t, tau) -> torch.Tensor:
    """``sum_j w_j max(0, 1 - (n_j . t)^2 / tau^2)`` for directions ``t (..., H, 3)``
    against ``normals (..., V, 3)`` -> ``(..., H)``."""
    r = torch.einsum("...hc,...vc->...hv", t, normals)
    return (weights[..., None, :] * (1 - (r * r) / (tau * tau)).clamp(min=0)).sum(-1)


def support(normals: torch.Tensor, weights: torch.Tensor, max_angle_deg: float):
    """The best robust support of the hypotheses anchored on view 0.

    Args:
        normals: ``(..., V, 3)`` plane normals, column 0 the reference view.
        weights: ``(..., V)`` their confidences (0: not seen).

    Returns:
        ``support (...)`` and the best hypothesis ``(..., 3)``.
    """
    tau = math.sin(math.radians(max_angle_deg))
    hyp = _hypotheses(normals)
    s = _support(normals, weights, hyp, tau)
    s[..., 0] = -1.0  # row 0 is no hypothesis
    best = s.argmax(-1)
    t = torch.gather(hyp, -2, best[..., None, None].expand(*best.shape, 1, 3))[..., 0, :]
    return s.max(-1).values, t


def fit_tangents(normals: torch.Tensor, weights: torch.Tensor, max_angle_deg: float):
    """The strand tangent of each point from its views' planes, outliers rejected.

    Args:
        normals: ``(N, V, 3)`` unit plane normals; column 0 is the reference view
            (the one the point was found in; it is always kept).
        weights: ``(N, V)`` confidences >= 0 (0: the view does not see the point).
        max_angle_deg: largest angle (degrees) between the tangent and an inlier's plane.

    Returns:
        ``tangent (N, 3)`` unit, undirected; ``inliers (N, V)`` bool;
        ``residual_deg (N,)``: the weighted RMS angle of the inliers to the tangent.
    """
    tau = math.sin(math.radians(max_angle_deg))
    _, t = support(normals, weights, max_angle_deg)
    for _ in range(2):  # least squares over the inliers, then the inliers again
        r = torch.einsum("nc,nvc->nv", t, normals).abs()
        inl = (r <= tau) & (weights > 0)
        inl[:, 0] = True
        w = weights * inl
        m = torch.einsum("nv,nvc,nvd->ncd", w, normals, normals)
        t = torch.linalg.eigh(m.double())[1][..., 0].to(normals.dtype)
    r = torch.einsum("nc,nvc->nv", t, normals).abs()
    inl = (r <= tau) & (weights > 0)
    inl[:, 0] = True
    w = weights * inl
    rms = torch.sqrt((w * r * r).sum(-1) / w.sum(-1).clamp(min=1e-12))
    return t, inl, torch.rad2deg(torch.asin(rms.clamp(max=1.0)))


def _seen(points: torch.Tensor, view: LineViews, slack: float, margin: float):
    """Where ``view`` sees ``points (..., 3)``: pixels ``uv (..., 2)``, flat pixel
    indices and the bool ``(...)`` -- inside the image and the mask's hull, not
    behind the head (``margin`` metres allowed) and no deeper than ``slack``
    behind the hair volume's surface."""
    cam = view.data.camera
    h, w = view.theta.shape
    uv, z = project(points, cam)
    iu, iv = uv[..., 0].round().long(), uv[..., 1].round().long()
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h) & (z > 1e-6)
    pix = iu.clamp(0, w - 1) + w * iv.clamp(0, h - 1)
    hull = torch.from_numpy(view.hull_depth).reshape(-1)[pix]
    head = torch.from_numpy(view.data.head_depth).reshape(-1)[pix]
    mask = torch.from_numpy(view.data.mask).reshape(-1)[pix]
    return uv, pix, inside & mask & (z <= hull + slack) & (z <= head + margin)


def _observe(points: torch.Tensor, view: LineViews, slack: float, margin: float):
    """Plane normals ``(..., 3)`` and weights ``(...)`` of ``points (..., 3)`` in ``view``:
    the orientation confidence where the view sees the point (:func:`_seen`), else 0."""
    uv, pix, seen = _seen(points, view, slack, margin)
    conf = torch.from_numpy(view.conf).reshape(-1)[pix]
    theta = torch.from_numpy(view.theta).reshape(-1)[pix]
    normals = plane_normals(view.data.camera, uv, theta)
    return normals, torch.where(seen, conf, torch.zeros_like(conf))


def _refine(score: torch.Tensor, best: torch.Tensor) -> torch.Tensor:
    """Sub-step offsets in [-0.5, 0.5] (steps) of the maxima ``best (P,)`` of
    ``score (P, K)``: the vertex of the parabola through it and its neighbours
    (0 at either end or where the score is not concave there)."""
    k = score.shape[1]
    pick = torch.arange(len(best))
    lo, hi = (best - 1).clamp(min=0), (best + 1).clamp(max=k - 1)
    s0, sm, sp = score[pick, best], score[pick, lo], score[pick, hi]
    curve = sm - 2 * s0 + sp
    ok = (best > 0) & (best < k - 1) & (curve < 0)
    delta = 0.5 * (sm - sp) / torch.where(ok, curve, -torch.ones_like(curve))
    return torch.where(ok, delta.clamp(-0.5, 0.5), torch.zeros_like(delta))


@dataclass
class RaySearch:
    """How :func:`line_points` searches each ray.

    Attributes:
        stride: every ``stride``-th mask pixel per axis starts a ray.
        offsets: ``(K,)`` depths searched relative to the hull's surface (metres,
            evenly spaced).
        max_angle_deg: largest angle between a tangent and an agreeing view's plane.
        min_views: views (the reference included) that must agree on a tangent.
        min_conf: orientation confidence a starting pixel needs.
        cue: ``"photo"`` (mean NCC of image patches over the neighbouring views,
            :mod:`recon.geometry.photo`) or ``"orientation"`` (:func:`support`).
        patch_radius: the photo patch's radius (pixels).
        neighbours: for the photo cue, the views compared with the reference.
        min_photo: the photo score a point needs (its NCC, in [-1, 1]).
    """

    stride: int
    offsets: np.ndarray
    max_angle_deg: float
    min_views: int
    min_conf: float
    cue: str = "photo"
    patch_radius: int = 3
    neighbours: tuple[int, ...] = ()
    min_photo: float = 0.2


@torch.no_grad()
def line_points(index: int, views: list[LineViews], search: RaySearch,
                photos: list[PhotoView] | None = None, chunk: int = 1024) -> tuple[torch.Tensor, ...]:  # fmt: skip
    """The oriented surface points found from view ``index``.

    Every ``search.stride``-th mask pixel (each axis) with an orientation
    confidence of at least ``search.min_conf`` and a hull depth is searched at
    ``hull depth + search.offsets`` (metres). The depth of the best score wins
    (the photo cue: :func:`recon.geometry.photo.photo_scores` against the
    views ``search.neighbours``; the orientation cue: :func:`support` against
    every view), refined between the steps by a parabola, and
    :func:`fit_tangents` over every view gives its tangent there.

    Returns ``points (M, 3)``, ``tangents (M, 3)``, ``confidence (M,)`` in [0, 1]
    (inlier share of the seeing views' weight times ``1 - rms / tau``),
    ``inliers (M,)`` (views that agree, the reference included) and ``photo
    (M,)`` (the photo score; NaN for the orientation cue), for the pixels with
    at least ``min_views`` inliers (and, for the photo cue, a photo score of
    at least ``min_photo``).
    """
    if search.cue not in ("photo", "orientation"):
        raise GroomfitError(f"geometry: unknown depth cue {search.cue!r}")
    if search.cue == "photo" and photos is None:
        raise GroomfitError("geometry: the photo cue needs the views' images")
    src = views[index]
    cam = src.data.camera
    others = [v for i, v in enumerate(views) if i != index]
    near = [i for i in search.neighbours if i != index]
    if search.cue == "photo" and not near:  # no view close enough to compare patches with
        return _no_points()
    h, w = src.theta.shape
    grid = np.zeros((h, w), dtype=bool)
    grid[search.stride // 2 :: search.stride, search.stride // 2 :: search.stride] = True
    rows, cols = np.nonzero(grid & (src.conf >= search.min_conf) & np.isfinite(src.hull_depth))
    offsets = np.asarray(search.offsets, np.float64)
    step = float(offsets[1] - offsets[0]) if len(offsets) > 1 else 0.0
    offs = torch.as_tensor(offsets, dtype=torch.float32)
    slack = float(offsets.max()) + step
    kinv = torch.as_tensor(np.linalg.inv(cam.K), dtype=torch.float32)
    rot = torch.as_tensor(cam.R, dtype=torch.float32)
    centre = torch.as_tensor(cam.center, dtype=torch.float32)
    tau = math.sin(math.radians(search.max_angle_deg))
    head_margin = 0.003  # metres: a point this close behind the head still counts as seen
    out: list[list[torch.Tensor]] = [[], [], [], [], []]
    for s in range(0, len(rows), chunk):
        r, c = rows[s : s + chunk], cols[s : s + chunk]
        uv = torch.from_numpy(np.stack([c, r], 1)).float()
        ray = torch.cat([uv, torch.ones(len(uv), 1)], 1) @ kinv.T @ rot  # world, z = 1
        depth = torch.from_numpy(src.hull_depth[r, c])[:, None] + offs[None]  # (P, K)
        pts = centre + depth[..., None] * ray[:, None]  # (P, K, 3)
        th = torch.from_numpy(src.theta[r, c])
        n0 = plane_normals(cam, uv, th)
        w0 = torch.from_numpy(src.conf[r, c])
        if search.cue == "photo":
            seen = torch.stack([_seen(pts, views[i], slack, head_margin)[2] for i in near], -1)
            score = photo_scores(photos[index], uv, depth, [photos[i] for i in near], seen,
                                 search.patch_radius)  # fmt: skip
        else:
            obs = [_observe(pts, v, slack, head_margin) for v in others]
            normals = torch.stack([n0[:, None].expand(-1, len(offs), -1), *[o[0] for o in obs]], -2)
            weights = torch.stack([w0[:, None].expand(-1, len(offs)), *[o[1] for o in obs]], -1)
            score, _ = support(normals, weights, search.max_angle_deg)
        best = score.argmax(-1)
        pick = torch.arange(len(best))
        best_depth = depth[pick, best] + _refine(score, best) * step
        point = centre + best_depth[:, None] * ray
        obs = [_observe(point, v, slack, head_margin) for v in others]
        nb = torch.stack([n0, *[o[0] for o in obs]], -2)
        wb = torch.stack([w0, *[o[1] for o in obs]], -1)
        t, inl, res = fit_tangents(nb, wb, search.max_angle_deg)
        share = (wb * inl).sum(-1) / wb.sum(-1).clamp(min=1e-12)
        conf = share * (1 - torch.sin(torch.deg2rad(res)) / tau).clamp(min=0)
        keep = inl.sum(-1) >= search.min_views
        photo = score[pick, best]
        if search.cue == "photo":
            keep &= photo >= search.min_photo
        else:
            photo = torch.full_like(photo, float("nan"))
        for lst, val in zip(out, (point, t, conf, inl.sum(-1), photo), strict=True):
            lst.append(val[keep])
    if not out[0]:
        return _no_points()
    return tuple(torch.cat(x) for x in out)


def _no_points() -> tuple[torch.Tensor, ...]:
    """The empty result of :func:`line_points`."""
    empty = torch.zeros(0, 3)
    return empty, empty.clone(), torch.zeros(0), torch.zeros(0, dtype=torch.long), torch.zeros(0)


def fuse(points: torch.Tensor, confidence: torch.Tensor, cell: float) -> torch.Tensor:
    """One point per ``cell``-metre grid cell: the most confident of each.

    Returns the kept indices ``(M,)`` into ``points (N, 3)``, most confident first.
    """
    if not len(points):
        return torch.zeros(0, dtype=torch.long)
    order = torch.argsort(confidence, descending=True, stable=True)
    key = torch.floor(points[order] / cell).long()
    key -= key.min(0).values
    span = key.max(0).values + 1
    flat = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]
    _, first = np.unique(flat.numpy(), return_index=True)
    return order[torch.from_numpy(np.sort(first))]
