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
along its ray, from just before the hull's surface to ``depth_range`` behind it:
the depth whose orientations agree best across the views (largest support)
wins -- LPMVS's line-based consistency, evaluated on a short stretch of each
ray instead of a full plane sweep.

Frame: the fit's (template head frame, metres); cameras pinhole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from recon.camera import Camera
from recon.distortion import project
from recon.geometry.volume import ViewData

__all__ = ["LineViews", "fit_tangents", "fuse", "line_points", "plane_normals", "support"]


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


def _observe(points: torch.Tensor, view: LineViews, slack: float, margin: float):
    """Plane normals ``(..., 3)`` and weights ``(...)`` of ``points (..., 3)`` in ``view``:
    weight 0 where the view cannot see the point (outside the image or mask,
    behind the head, or deeper than ``slack`` behind the hair volume's surface)."""
    cam = view.data.camera
    h, w = view.theta.shape
    uv, z = project(points, cam)
    iu, iv = uv[..., 0].round().long(), uv[..., 1].round().long()
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h) & (z > 1e-6)
    pix = iu.clamp(0, w - 1) + w * iv.clamp(0, h - 1)
    conf = torch.from_numpy(view.conf).reshape(-1)[pix]
    hull = torch.from_numpy(view.hull_depth).reshape(-1)[pix]
    head = torch.from_numpy(view.data.head_depth).reshape(-1)[pix]
    seen = inside & (z <= hull + slack) & (z <= head + margin)
    theta = torch.from_numpy(view.theta).reshape(-1)[pix]
    return plane_normals(cam, uv, theta), torch.where(seen, conf, torch.zeros_like(conf))


@torch.no_grad()
def line_points(index: int, views: list[LineViews], *, stride: int, offsets: np.ndarray,
                max_angle_deg: float, min_views: int, min_conf: float,
                chunk: int = 2048) -> tuple[torch.Tensor, ...]:  # fmt: skip
    """The oriented surface points found from view ``index``.

    Every ``stride``-th mask pixel (each axis) with an orientation confidence of
    at least ``min_conf`` and a hull depth is searched at ``hull depth +
    offsets (K,)`` (metres); the depth of largest :func:`support` wins, and
    :func:`fit_tangents` gives its tangent there.

    Returns ``points (M, 3)``, ``tangents (M, 3)``, ``confidence (M,)`` in [0, 1]
    (inlier share of the seeing views' weight times ``1 - rms / tau``) and
    ``inliers (M,)`` (views that agree, the reference included), for the pixels
    with at least ``min_views`` inliers.
    """
    src = views[index]
    cam = src.data.camera
    others = [v for i, v in enumerate(views) if i != index]
    h, w = src.theta.shape
    grid = np.zeros((h, w), dtype=bool)
    grid[stride // 2 :: stride, stride // 2 :: stride] = True
    rows, cols = np.nonzero(grid & (src.conf >= min_conf) & np.isfinite(src.hull_depth))
    offs = torch.as_tensor(offsets, dtype=torch.float32)
    slack = float(offsets.max()) + float(offsets[1] - offsets[0] if len(offsets) > 1 else 0.0)
    kinv = torch.as_tensor(np.linalg.inv(cam.K), dtype=torch.float32)
    rot = torch.as_tensor(cam.R, dtype=torch.float32)
    centre = torch.as_tensor(cam.center, dtype=torch.float32)
    head_margin = 0.003  # metres: a point this close behind the head still counts as seen
    out: list[list[torch.Tensor]] = [[], [], [], []]
    for s in range(0, len(rows), chunk):
        r, c = torch.from_numpy(rows[s : s + chunk]), torch.from_numpy(cols[s : s + chunk])
        uv = torch.stack([c, r], 1).float()
        ray = torch.cat([uv, torch.ones(len(uv), 1)], 1) @ kinv.T @ rot  # world, z = 1
        d = torch.from_numpy(src.hull_depth[rows[s : s + chunk], cols[s : s + chunk]])
        pts = centre + (d[:, None, None] + offs[None, :, None]) * ray[:, None]  # (P, K, 3)
        th = torch.from_numpy(src.theta[rows[s : s + chunk], cols[s : s + chunk]])
        n0 = plane_normals(cam, uv, th)[:, None].expand(-1, len(offs), -1)
        w0 = torch.from_numpy(src.conf[rows[s : s + chunk], cols[s : s + chunk]])
        obs = [_observe(pts, v, slack, head_margin) for v in others]
        normals = torch.stack([n0, *[o[0] for o in obs]], -2)  # (P, K, V, 3)
        weights = torch.stack([w0[:, None].expand(-1, len(offs)), *[o[1] for o in obs]], -1)
        score, _ = support(normals, weights, max_angle_deg)
        best = score.argmax(-1)
        pick = torch.arange(len(best))
        nb, wb = normals[pick, best], weights[pick, best]
        t, inl, res = fit_tangents(nb, wb, max_angle_deg)
        tau = math.sin(math.radians(max_angle_deg))
        share = (wb * inl).sum(-1) / wb.sum(-1).clamp(min=1e-12)
        conf = share * (1 - torch.sin(torch.deg2rad(res)) / tau).clamp(min=0)
        keep = inl.sum(-1) >= min_views
        for lst, val in zip(out, (pts[pick, best], t, conf, inl.sum(-1)), strict=True):
            lst.append(val[keep])
    if not out[0]:
        empty = torch.zeros(0, 3)
        return empty, empty.clone(), torch.zeros(0), torch.zeros(0, dtype=torch.long)
    return tuple(torch.cat(x) for x in out)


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
