"""Projecting strands into the views: visibility (not differentiable) and
differentiable sampling of per-view target maps at the projected points.

The fitting (:mod:`recon.fit`) asks two questions of every view, every step:

* *Which strand points does this view see?* :func:`visibility` answers without
  gradients, from a z-buffer of the hair samples themselves (only the front
  layer of hair shows its orientation in a photo) and the head's depth map
  (hair behind the head is hidden). Points not hidden by the head are
  ``unoccluded``: they must fall inside the hair silhouette whether or not
  other hair covers them.
* *What do the photos say at those points?* :func:`sample_maps` reads
  per-view maps (orientation field, distance to the hair mask) bilinearly at
  the projected positions, differentiably in the positions.

Projection itself is :func:`recon.distortion.project`: the COLMAP camera
models in torch (kornia's camera models cover the pinhole and OpenCV's
radial-tangential model only, and captures come from COLMAP). Captures are
undistorted on load (:func:`recon.capture.load_capture`), so in practice the
cameras are pinhole; distorted cameras project the same way.
:func:`project_views` and :func:`sample_views` do the same for every view at
once (one matrix product and one ``grid_sample`` for pinhole views of one
size), for stage 5c's per-strand fit.

Conventions: pixel centres at integer coordinates (SPEC §2), ``uv = (u, v)``
= (column, row); depths in the cameras' world units (metres in the head frame).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

from recon.camera import Camera
from recon.distortion import PINHOLE_MODELS, project

__all__ = [
    "ViewMaps",
    "project",
    "project_views",
    "head_depth",
    "visibility",
    "sample_maps",
    "sample_views",
    "orientation_field",
    "reference_visibility",
    "nearest_points",
]


@dataclass
class ViewMaps:
    """What the losses compare against in one view (built by :func:`recon.fit`).

    Attributes:
        camera: the view's camera in the fitting frame.
        field: ``(3, H, W)`` orientation field ``[w, w cos 2θ, w sin 2θ]``
            (:func:`orientation_field`).
        outside: ``(H, W)`` distance in pixels from each pixel to the hair
            mask (0 inside the mask).
        mask_pixels: ``(M, 2)`` float ``(u, v)`` pixels of the hair mask (a
            seeded sample) that the strands should cover.
        head_depth: ``(H, W)`` depth of the head surface (inf where none).
        pixel_field: ``(M, 3)`` the orientation field at ``mask_pixels``.
        mask_index: ``(M,)`` int64 flat pixel index of each of ``mask_pixels``
            (set on construction).
        mask_area: pixels in the hair mask (set on construction).
    """

    camera: Camera
    field: torch.Tensor
    outside: torch.Tensor
    mask_pixels: torch.Tensor
    head_depth: torch.Tensor
    pixel_field: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if self.pixel_field is None:
            px = self.mask_pixels.round().long()
            self.pixel_field = self.field[:, px[:, 1], px[:, 0]].T.contiguous()
        # flat pixel indices of mask_pixels (nearest_points' fixed targets)
        self.mask_index = _pixel(self.mask_pixels, *self.size)[0].cpu().numpy()
        self.mask_area = int((self.outside <= 0).sum())

    @property
    def size(self) -> tuple[int, int]:
        return int(self.field.shape[1]), int(self.field.shape[2])


def orientation_field(theta: np.ndarray, conf: np.ndarray, mask: np.ndarray) -> torch.Tensor:
    """Doubled-angle orientation field of one view.

    Args:
        theta: ``(H, W)`` undirected angle in [0, π) (NaN where unmeasured).
        conf: ``(H, W)`` confidence in [0, 1].
        mask: ``(H, W)`` bool hair mask.

    Returns:
        ``(3, H, W)`` float32 ``[w, w cos 2θ, w sin 2θ]`` with ``w = conf`` inside
        the mask where θ is finite and 0 elsewhere. Doubling the angle makes θ and
        θ + π the same vector, so bilinear sampling never averages across the
        0/π wrap-around.
    """
    theta = np.asarray(theta, dtype=np.float32)
    if theta.ndim != 2 or np.shape(conf) != theta.shape or np.shape(mask) != theta.shape:
        raise ValueError("theta, conf and mask must be (H, W) arrays of one size")
    ok = np.isfinite(theta) & np.asarray(mask, dtype=bool)
    w = np.where(ok, np.clip(np.nan_to_num(np.asarray(conf, np.float32)), 0.0, 1.0), 0.0)
    t = np.where(ok, theta, 0.0)
    return torch.from_numpy(np.stack([w, w * np.cos(2 * t), w * np.sin(2 * t)]).astype(np.float32))


def head_depth(camera: Camera, vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """``(H, W)`` depth of a mesh (``vertices (V, 3)``, ``faces (F, 3)``) seen by
    ``camera`` (inf where the mesh is not)."""
    from recon.raster import rasterize_triangles

    uv, z = project(vertices.double(), camera)
    depth, _, _ = rasterize_triangles(
        torch.cat([uv, z[:, None]], 1).float(), faces.long(), camera.height, camera.width
    )
    return depth


def _pixel_coords(uv: torch.Tensor, height: int, width: int):
    """Column and row ``(N,)`` of the nearest pixel of each ``uv (N, 2)``,
    clamped into the image, and whether it lies in the image."""
    iu, iv = uv[:, 0].round().long(), uv[:, 1].round().long()
    inside = (iu >= 0) & (iu < width) & (iv >= 0) & (iv < height)
    return iu.clamp(0, width - 1), iv.clamp(0, height - 1), inside


def _pixel(uv: torch.Tensor, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest pixel of each ``uv (N, 2)`` (flat index) and whether it lies in the image."""
    iu, iv, inside = _pixel_coords(uv, height, width)
    return iu + width * iv, inside


@torch.no_grad()
def visibility(
    uv: torch.Tensor,
    depth: torch.Tensor,
    head: torch.Tensor,
    *,
    cell: int = 4,
    layer: float = 0.01,
    head_margin: float = 0.003,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Which projected hair points a view sees.

    Args:
        uv: ``(N, 2)`` pixels; depth: ``(N,)`` along the optical axis.
        head: ``(H, W)`` head depth map (inf where no head).
        cell: z-buffer cell size in pixels (coarser than a pixel: the samples
            are sparse, a strand every few pixels).
        layer: thickness of the visible front layer (depth units): points
            within ``layer`` of the nearest hair sample of their cell are seen.
        head_margin: a point counts as behind the head when deeper than the
            head surface by more than this.

    Returns:
        ``unoccluded (N,)``: in front of the camera, inside the image and not
        behind the head; ``front (N,)``: unoccluded and in the front layer of
        the hair.
    """
    if uv.ndim != 2 or uv.shape[1] != 2 or depth.shape != uv.shape[:1]:
        raise ValueError(
            f"uv must be (N, 2) and depth (N,), got {tuple(uv.shape)}, {tuple(depth.shape)}"
        )
    h, w = head.shape
    iu, iv, inside = _pixel_coords(uv, h, w)
    pix = iu + w * iv
    unoccluded = inside & (depth > 1e-6) & (depth <= head.reshape(-1)[pix] + head_margin)
    cw, ch = (w + cell - 1) // cell, (h + cell - 1) // cell
    key = iu // cell + cw * (iv // cell)
    far = torch.full((cw * ch,), float("inf"), dtype=depth.dtype, device=depth.device)
    zmin = far.scatter_reduce(0, key[unoccluded], depth[unoccluded], "amin", include_self=True)
    front = unoccluded & (depth <= zmin[key] + layer)
    return unoccluded, front


def reference_visibility(uv, depth, head, *, cell=4, layer=0.01, head_margin=0.003):
    """:func:`visibility` by plain Python loops (slow; for tests)."""
    h, w = head.shape
    n = len(uv)
    unocc = [False] * n
    zmin: dict[tuple[int, int], float] = {}
    for i in range(n):
        iu, iv = round(float(uv[i, 0])), round(float(uv[i, 1]))
        if (
            0 <= iu < w
            and 0 <= iv < h
            and depth[i] > 1e-6
            and depth[i] <= head[iv, iu] + head_margin
        ):
            unocc[i] = True
            key = (iu // cell, iv // cell)
            zmin[key] = min(zmin.get(key, float("inf")), float(depth[i]))
    front = [False] * n
    for i in range(n):
        if unocc[i]:
            key = (round(float(uv[i, 0])) // cell, round(float(uv[i, 1])) // cell)
            front[i] = float(depth[i]) <= zmin[key] + layer
    return torch.tensor(unocc), torch.tensor(front)


def sample_maps(maps: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``maps (C, H, W)`` at ``uv (N, 2)`` -> ``(N, C)``.

    Pixel centres are at integers (``align_corners=True``); outside the image
    the border value is used. Differentiable in ``uv`` (and ``maps``).
    """
    if maps.ndim != 3 or uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(
            f"maps must be (C, H, W) and uv (N, 2), got {tuple(maps.shape)}, {tuple(uv.shape)}"
        )
    c, h, w = maps.shape
    scale = torch.tensor(
        [2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)], dtype=uv.dtype, device=uv.device
    )
    grid = (uv * scale - 1.0).reshape(1, 1, -1, 2)
    out = F.grid_sample(
        maps[None].to(uv.dtype), grid, mode="bilinear", padding_mode="border", align_corners=True
    )
    return out[0, :, 0].T


def project_views(
    points: torch.Tensor, cameras: Sequence[Camera]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Project ``points (N, 3)`` into every camera at once: ``uv (V, N, 2)``
    pixels and ``depth (V, N)``, the values of :func:`project` per view.

    Pinhole cameras (an undistorted capture's) take one matrix product with
    their stacked ``(V, 3, 4)`` projections; any other model, :func:`project`
    view by view. Differentiable in ``points``.
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {tuple(points.shape)}")
    if not cameras:
        raise ValueError("project_views needs at least one camera")
    if any(c.model not in PINHOLE_MODELS for c in cameras):
        pairs = [project(points, c) for c in cameras]
        return torch.stack([uv for uv, _ in pairs]), torch.stack([z for _, z in pairs])
    rows = []
    for c in cameras:  # u z, v z and z as rows acting on (x, y, z, 1), as project computes them
        Rt = np.concatenate([c.R, c.t[:, None]], axis=1)
        K = c.K
        rows.append([K[0, 0] * Rt[0] + K[0, 1] * Rt[1] + K[0, 2] * Rt[2],
                     K[1, 1] * Rt[1] + K[1, 2] * Rt[2], Rt[2]])  # fmt: skip
    M = torch.as_tensor(np.asarray(rows), dtype=points.dtype, device=points.device)  # (V, 3, 4)
    return _PinholeViews.apply(points, M)


class _PinholeViews(torch.autograd.Function):
    """``points (N, 3)`` through ``M (V, 3, 4)`` (rows giving ``u z``, ``v z``
    and ``z``) -> ``uv (V, N, 2)``, ``z (V, N)``, as :func:`project` computes
    them (``z`` within 1e-9 of 0 is taken as 1e-9). Its backward is the
    analytic chain rule, one pass over ``(V, N)`` and one product with
    ``M``: autograd through the division and the slices took 60 % of a
    stage 5c fit step's backward."""

    @staticmethod
    def forward(ctx, points: torch.Tensor, M: torch.Tensor):
        cam = torch.matmul(points, M[:, :, :3].transpose(1, 2)) + M[:, None, :, 3]  # (V, N, 3)
        z = cam[..., 2]
        kept = z.abs() >= 1e-9
        inverse = torch.where(kept, z, torch.full_like(z, 1e-9)).reciprocal()
        uv = cam[..., :2] * inverse[..., None]
        ctx.save_for_backward(M, uv, inverse, kept)
        ctx.set_materialize_grads(False)
        return uv, z

    @staticmethod
    def backward(ctx, grad_uv: torch.Tensor | None, grad_z: torch.Tensor | None):
        M, uv, inverse, kept = ctx.saved_tensors
        R = M[:, :, :3]  # d(u z, v z, z)/d(x, y, z), per view
        grad_depth = torch.zeros_like(inverse) if grad_z is None else grad_z
        if grad_uv is None:
            return torch.einsum("vn,vc->nc", grad_depth, R[:, 2]), None
        grad_uvz = grad_uv * inverse[..., None]  # u = (u z) / z: d/d(u z) = 1/z, d/dz = -u/z
        grad_depth = grad_depth - torch.where(kept, (grad_uvz * uv).sum(-1), 0.0)
        grad = torch.einsum("vnr,vrc->nc", grad_uvz, R[:, :2])
        return grad + torch.einsum("vn,vc->nc", grad_depth, R[:, 2]), None


def sample_views(maps: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of each view's ``maps (V, C, H, W)`` at its own
    ``uv (V, N, 2)`` -> ``(V, N, C)``: :func:`sample_maps` for every view in
    one ``grid_sample`` (the views share one image size). Differentiable in
    ``uv``."""
    if maps.ndim != 4 or uv.ndim != 3 or uv.shape[2] != 2 or len(uv) != len(maps):
        raise ValueError(
            f"maps must be (V, C, H, W) and uv (V, N, 2), got {tuple(maps.shape)}, "
            f"{tuple(uv.shape)}"
        )
    _, _, h, w = maps.shape
    scale = torch.tensor(
        [2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)], dtype=uv.dtype, device=uv.device
    )
    grid = (uv * scale - 1.0)[:, None]  # (V, 1, N, 2)
    out = F.grid_sample(
        maps.to(uv.dtype), grid, mode="bilinear", padding_mode="border", align_corners=True
    )
    return out[:, :, 0].transpose(1, 2)


@torch.no_grad()
def nearest_points(
    uv: torch.Tensor, targets: torch.Tensor, height: int, width: int,
    target_pixels: np.ndarray | None = None,
) -> torch.Tensor:  # fmt: skip
    """Index of the nearest of ``uv (N, 2)`` for each of ``targets (M, 2)``,
    to pixel accuracy, through a labelled distance transform of the points'
    pixels (``O(H W)``; brute force is ``O(N M)``). Points outside the image
    are ignored; with none inside, every index is 0. ``target_pixels``: the
    targets' flat pixel indices ``(M,)`` when known (fixed targets, such as a
    view's mask pixels: :attr:`ViewMaps.mask_index`).

    Returns ``(M,)`` int64 indices into ``uv``.
    """
    import cv2

    if uv.ndim != 2 or uv.shape[1] != 2 or targets.ndim != 2 or targets.shape[1] != 2:
        raise ValueError("uv and targets must be (N, 2) and (M, 2)")
    pix, inside = _pixel(uv, height, width)
    m = len(targets)
    if not bool(inside.any()):
        return torch.zeros(m, dtype=torch.long, device=uv.device)
    idx = torch.nonzero(inside)[:, 0]
    owner = np.full(height * width, -1, dtype=np.int64)
    owner[pix[idx].cpu().numpy()] = idx.cpu().numpy()  # one point per pixel (the last)
    img = np.where(owner >= 0, 0, 1).astype(np.uint8).reshape(height, width)
    _, labels = cv2.distanceTransformWithLabels(img, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    seeds = owner[np.flatnonzero(owner >= 0)]  # label k is the k-th zero pixel in raster order
    if target_pixels is None:
        target_pixels = _pixel(targets, height, width)[0].cpu().numpy()
    lab = labels.reshape(-1)[target_pixels] - 1
    return torch.from_numpy(seeds[lab]).to(uv.device)
