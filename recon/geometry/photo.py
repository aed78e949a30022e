"""Photo-consistency of depth hypotheses along the rays of a reference view.

A hypothesis is a depth ``d`` along the ray of a reference pixel. Its small
patch of the reference image (a ``(2r+1)^2`` grid of pixels around the ray's)
is carried to a neighbouring view on the plane parallel to the reference
image at depth ``d`` and compared there by normalised cross-correlation (NCC):
near 1 when the photos agree, as they do where the hypothesis is on the hair
the reference pixel sees. Hair is strongly textured across its strands, so the
NCC peaks sharply at the right depth, much more than the agreement of 2D
orientations does (neighbouring strands share a flow). The score of a
hypothesis is the mean NCC over the neighbours that see it; it is the
classical plane-sweep cost of multi-view stereo, evaluated only on a short
stretch of each ray.

Pinhole cameras only (the geometry stage's): the projection of ``C + d r`` is
``a + d b`` in homogeneous pixels, so carrying a patch is two matrix products.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import kornia
import numpy as np
import torch
import torch.nn.functional as F

from recon.camera import Camera

__all__ = [
    "PhotoView",
    "ncc",
    "neighbours",
    "patch_offsets",
    "photo_scores",
    "photo_scores_reference",
    "ray_patches",
]


@dataclass
class PhotoView:
    """A view's camera and grey image.

    Attributes:
        camera: pinhole camera (fit frame).
        gray: ``(1, 1, H, W)`` float32 luminance in [0, 1].
    """

    camera: Camera
    gray: torch.Tensor

    @staticmethod
    def build(camera: Camera, image: np.ndarray) -> PhotoView:
        """From an ``(H, W, 3)`` uint8 (or [0, 1] float) RGB image."""
        img = torch.from_numpy(np.ascontiguousarray(image)).float()
        if image.dtype == np.uint8:
            img = img / 255.0
        gray = kornia.color.rgb_to_grayscale(img.permute(2, 0, 1)[None])
        return PhotoView(camera, gray.contiguous())


def neighbours(cameras: list[Camera], index: int, count: int, max_angle_deg: float) -> list[int]:
    """The ``count`` views whose optical axes are closest in angle to view
    ``index``'s, among those within ``max_angle_deg`` (closest first)."""
    axis = [np.asarray(c.R)[2] for c in cameras]
    cos = [float(np.dot(axis[index], a)) for a in axis]
    limit = math.cos(math.radians(max_angle_deg))
    near = [j for j in np.argsort(cos)[::-1] if j != index and cos[j] >= limit]
    return [int(j) for j in near[:count]]


def patch_offsets(radius: int) -> torch.Tensor:
    """``(S, 2)`` pixel offsets of a ``(2 radius + 1)^2`` square patch, centre first."""
    g = torch.arange(-radius, radius + 1, dtype=torch.float32)
    o = torch.stack(torch.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)
    centre = (o == 0).all(-1)
    return torch.cat([o[centre], o[~centre]])


def ray_patches(camera: Camera, uv: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """``(P, S, 3)`` world directions of the rays through ``uv (P, 2) + offsets (S, 2)``,
    scaled so that their depth (camera z) is 1: the point at depth ``d`` is
    ``camera.center + d * ray``."""
    kinv = torch.as_tensor(np.linalg.inv(camera.K), dtype=torch.float32)
    rot = torch.as_tensor(camera.R, dtype=torch.float32)
    px = uv[:, None] + offsets[None]
    return torch.cat([px, torch.ones_like(px[..., :1])], -1) @ kinv.T @ rot


def _sample(gray: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``gray (1, 1, H, W)`` at pixels ``uv (..., 2)`` -> ``(...)``
    (pixel centres at integers; outside: the border's value)."""
    h, w = gray.shape[-2:]
    g = torch.stack(
        [uv[..., 0] * (2 / max(w - 1, 1)) - 1, uv[..., 1] * (2 / max(h - 1, 1)) - 1], -1
    )
    out = F.grid_sample(gray, g.reshape(1, -1, 1, 2), align_corners=True, padding_mode="border")
    return out.reshape(uv.shape[:-1])


def ncc(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Normalised cross-correlation over the last axis (broadcast), in [-1, 1]
    (0 where either patch is flat)."""
    a = a - a.mean(-1, keepdim=True)
    b = b - b.mean(-1, keepdim=True)
    den = (a.norm(dim=-1) * b.norm(dim=-1)).clamp(min=1e-6)
    return (a * b).sum(-1) / den


def _grid_matrix(gray: torch.Tensor) -> np.ndarray:
    """``(3, 3)`` taking homogeneous pixels of an image ``gray (1, 1, H, W)`` to
    homogeneous ``grid_sample`` coordinates (``align_corners=True``), as
    :func:`_sample` normalises them."""
    h, w = gray.shape[-2:]
    return np.array([[2 / max(w - 1, 1), 0, -1], [0, 2 / max(h - 1, 1), -1], [0, 0, 1]])


def photo_scores(src: PhotoView, uv: torch.Tensor, depths: torch.Tensor, others: list[PhotoView],
                 seen: torch.Tensor, radius: int) -> torch.Tensor:  # fmt: skip
    """The mean NCC of each depth hypothesis over the neighbours that see it.

    Args:
        src: the reference view.
        uv: ``(P, 2)`` reference pixels.
        depths: ``(P, K)`` hypotheses (metres, camera z of ``src``).
        others: the ``J`` neighbouring views.
        seen: ``(P, K, J)`` bool, whether neighbour ``j`` sees hypothesis ``(p, k)``.
        radius: patch radius (pixels).

    Returns:
        ``(P, K)`` scores in [-1, 1]; -1 where no neighbour sees the hypothesis.

    The same scores as :func:`photo_scores_reference` (to float rounding) in
    about half the time: the normalisation of ``grid_sample``'s coordinates is
    folded into each neighbour's projection, the perspective division is one
    reciprocal per hypothesis pixel, and the reference patches are centred once.
    """
    if uv.ndim != 2 or uv.shape[-1] != 2 or depths.shape[0] != len(uv):
        raise ValueError(f"uv must be (P, 2) and depths (P, K), got {tuple(uv.shape)}, "
                         f"{tuple(depths.shape)}")  # fmt: skip
    if seen.shape != (*depths.shape, len(others)):
        raise ValueError(f"seen must be {(*depths.shape, len(others))}, got {tuple(seen.shape)}")
    offsets = patch_offsets(radius)
    rays = ray_patches(src.camera, uv, offsets)  # (P, S, 3)
    ref = _sample(src.gray, uv[:, None] + offsets[None])  # (P, S)
    ref = ref - ref.mean(-1, keepdim=True)
    ref_norm = ref.norm(dim=-1)[:, None]  # (P, 1)
    centre = np.asarray(src.camera.center, np.float64)
    d = depths[:, :, None]  # (P, K, 1)
    total = torch.zeros(depths.shape)
    count = torch.zeros(depths.shape)
    for j, view in enumerate(others):
        # the point at depth d of a patch ray is a + d b in the neighbour's
        # homogeneous grid coordinates
        m = _grid_matrix(view.gray) @ view.camera.K
        kr = torch.as_tensor(m @ view.camera.R, dtype=torch.float32)
        a = torch.as_tensor(m @ (view.camera.R @ centre + view.camera.t), dtype=torch.float32)
        bx, by, bz = (rays @ kr.T)[:, None].unbind(-1)  # (P, 1, S) each
        inv = torch.addcmul(a[2:], d, bz).clamp_(min=1e-9).reciprocal_()  # (P, K, S)
        grid = torch.empty(2, *inv.shape)  # x and y planes: contiguous writes
        torch.addcmul(a[0:1], d, bx, out=grid[0]).mul_(inv)
        torch.addcmul(a[1:2], d, by, out=grid[1]).mul_(inv)
        out = F.grid_sample(view.gray, grid.permute(1, 2, 3, 0).reshape(1, -1, 1, 2),
                            align_corners=True, padding_mode="border").reshape(inv.shape)  # fmt: skip
        out = out - out.mean(-1, keepdim=True)
        score = torch.einsum("ps,pks->pk", ref, out) / (ref_norm * out.norm(dim=-1)).clamp(min=1e-6)
        vis = seen[..., j]
        total += torch.where(vis, score, torch.zeros_like(score))
        count += vis
    return torch.where(count > 0, total / count.clamp(min=1), torch.full_like(total, -1.0))


def photo_scores_reference(src: PhotoView, uv: torch.Tensor, depths: torch.Tensor,
                           others: list[PhotoView], seen: torch.Tensor,
                           radius: int) -> torch.Tensor:  # fmt: skip
    """:func:`photo_scores` the plain way (the test reference): every hypothesis's
    patch projected into each neighbour, divided, sampled and correlated by :func:`ncc`."""
    offsets = patch_offsets(radius)
    rays = ray_patches(src.camera, uv, offsets)  # (P, S, 3)
    ref = _sample(src.gray, uv[:, None] + offsets[None])  # (P, S)
    centre = torch.as_tensor(src.camera.center, dtype=torch.float32)
    total = torch.zeros(depths.shape)
    count = torch.zeros(depths.shape)
    for j, view in enumerate(others):
        kr = torch.as_tensor(view.camera.K @ view.camera.R, dtype=torch.float32)
        kt = torch.as_tensor(view.camera.K @ view.camera.t, dtype=torch.float32)
        a = centre @ kr.T + kt  # (3,)
        b = rays @ kr.T  # (P, S, 3)
        hom = a + depths[:, :, None, None] * b[:, None]  # (P, K, S, 3)
        px = hom[..., :2] / hom[..., 2:].clamp(min=1e-9)
        score = ncc(ref[:, None], _sample(view.gray, px))
        vis = seen[..., j]
        total += torch.where(vis, score, torch.zeros_like(score))
        count += vis
    return torch.where(count > 0, total / count.clamp(min=1), torch.full_like(total, -1.0))
