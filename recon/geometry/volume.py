"""The hair volume: an occupancy grid carved by the hair masks, and the depth of
its first surface in every view.

A voxel is hair when the views that see it agree: every view whose image holds
the voxel's projection and whose head does not hide it votes, inside the mask
(dilated by the voxel's footprint, so the hull is conservative) or outside.
The voxel survives when at most ``k`` views vote against it and at least
``min_views`` for it, so one wrong mask (or a bumped camera) among many carves
nothing away. Voxels inside the head (its SDF) are removed.

Everything is in the fit's frame: the template head frame, metres, with the
head scaled by the alignment's per-axis scale (:mod:`recon.stages`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from prior import GroomfitError
from recon.camera import Camera
from recon.distortion import project

__all__ = [
    "Volume",
    "ViewData",
    "carve",
    "hair_volume",
    "mask_agreement",
    "splat_depth",
    "surface_depth",
    "surface_voxels",
]

_CHUNK = 1 << 20  # voxels projected at a time (bounds memory)


@dataclass
class Volume:
    """A boolean occupancy grid.

    Attributes:
        occupied: ``(nx, ny, nz)`` bool, True = hair.
        origin: ``(3,)`` float64 centre of voxel ``(0, 0, 0)`` (metres).
        voxel: edge length (metres).
    """

    occupied: np.ndarray
    origin: np.ndarray
    voxel: float

    def centres(self, index: np.ndarray | None = None) -> np.ndarray:
        """``(M, 3)`` centres of voxels ``index (M, 3)`` (default: every occupied one)."""
        idx = np.argwhere(self.occupied) if index is None else np.asarray(index)
        return self.origin + self.voxel * idx.astype(np.float64)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo (3,), hi (3,))`` corners of the occupied voxels (metres)."""
        c = self.centres()
        if not len(c):
            raise GroomfitError("the hair volume is empty: no voxel is inside the masks")
        half = 0.5 * self.voxel
        return c.min(axis=0) - half, c.max(axis=0) + half


@dataclass
class ViewData:
    """What carving and ray tests need of one view.

    Attributes:
        camera: pinhole camera in the fit's frame.
        mask: ``(H, W)`` bool hair mask.
        outside: ``(H, W)`` float32 distance (px) from each pixel to the mask.
        head_depth: ``(H, W)`` float32 depth of the head (inf where none).
    """

    camera: Camera
    mask: np.ndarray
    outside: np.ndarray
    head_depth: np.ndarray

    @staticmethod
    def build(camera: Camera, mask: np.ndarray, head_depth: np.ndarray) -> ViewData:
        import cv2

        if camera.model not in ("PINHOLE", "SIMPLE_PINHOLE"):
            raise GroomfitError(
                f"camera {camera.name!r}: hair geometry needs pinhole cameras "
                "(load the capture with undistortion)"
            )
        mask = np.asarray(mask, dtype=bool)
        outside = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
        return ViewData(
            camera, mask, outside.astype(np.float32), np.asarray(head_depth, np.float32)
        )


def _pixels(uv: torch.Tensor, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat index of the nearest pixel of ``uv (N, 2)`` and whether it is in the image."""
    iu, iv = uv[:, 0].round().long(), uv[:, 1].round().long()
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    return iu.clamp(0, w - 1) + w * iv.clamp(0, h - 1), inside


def _votes(points: torch.Tensor, view: ViewData, voxel: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Whether ``view`` sees each of ``points (N, 3)`` and, if so, puts it outside
    its mask dilated by the voxel's footprint: ``(seen (N,), against (N,))``.
    Outside the image counts as seen and outside (the hair is framed in every
    view, or ``k`` forgives it); hidden behind the head as not seen."""
    cam = view.camera
    h, w = view.mask.shape
    uv, z = project(points, cam)
    pix, inside = _pixels(uv, h, w)
    inside &= z > 1e-6
    head = torch.from_numpy(view.head_depth).reshape(-1)[pix]
    seen = ~inside | (z <= head + voxel)  # hidden by the head: this view cannot tell
    radius = float(cam.K[0, 0]) * voxel * (0.5 * math.sqrt(3.0)) / z.clamp(min=1e-6) + 0.5
    out = ~inside | (torch.from_numpy(view.outside).reshape(-1)[pix] > radius)
    return seen, seen & out


@torch.no_grad()
def carve(views: list[ViewData], lo: np.ndarray, hi: np.ndarray, voxel: float, k: int,
          min_views: int, inside_head) -> Volume:  # fmt: skip
    """Carve the box ``[lo, hi] (3,)`` at ``voxel`` metres.

    A voxel survives when at most ``k`` of the views that see it put it outside
    their (dilated) mask, at least ``min_views`` put it inside, and
    ``inside_head(points (N, 3) float32 tensor) -> (N,) bool`` is False.
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    n = np.maximum(np.ceil((hi - lo) / voxel).astype(int), 1)
    if int(np.prod(n)) > 200_000_000:
        raise GroomfitError(
            f"the hair volume would have {int(np.prod(n))} voxels; use larger voxels"
        )
    origin = lo + 0.5 * voxel
    axes = [
        torch.arange(int(m), dtype=torch.float32) * voxel + float(o)
        for m, o in zip(n, origin, strict=True)
    ]
    occupied = torch.zeros(int(np.prod(n)), dtype=torch.bool)
    flat = torch.arange(int(np.prod(n)))
    for s in range(0, len(flat), _CHUNK):
        idx = flat[s : s + _CHUNK]
        ii, jj, kk = idx // (n[1] * n[2]), (idx // n[2]) % n[1], idx % n[2]
        pts = torch.stack([axes[0][ii], axes[1][jj], axes[2][kk]], 1)
        agree = torch.zeros(len(idx), dtype=torch.int32)
        against = torch.zeros(len(idx), dtype=torch.int32)
        for v in views:
            seen, out = _votes(pts, v, voxel)
            agree += seen & ~out
            against += out
        keep = (against <= k) & (agree >= min_views)
        if keep.any():
            keep[keep.clone()] = ~inside_head(pts[keep])
        occupied[idx] = keep
    return Volume(occupied.reshape(*n.tolist()).numpy(), origin, float(voxel))


def hair_volume(views: list[ViewData], box: tuple[np.ndarray, np.ndarray], voxel: float, k: int,
                min_views: int, inside_head) -> Volume:  # fmt: skip
    """The hair volume at ``voxel`` metres: carved coarsely (4x ``voxel``, at
    most 1 cm) over ``box``, then finely over the coarse hull's bounds."""
    coarse_voxel = max(voxel, min(4.0 * voxel, 0.01))
    coarse = carve(views, box[0], box[1], coarse_voxel, k, min_views, inside_head)
    lo, hi = coarse.bounds()
    return carve(views, lo - coarse_voxel, hi + coarse_voxel, voxel, k, min_views, inside_head)


def surface_voxels(volume: Volume) -> np.ndarray:
    """``(M, 3)`` int indices of occupied voxels with an empty 6-neighbour."""
    occ = np.pad(volume.occupied, 1)
    inner = occ[1:-1, 1:-1, 1:-1]
    full = np.ones_like(inner)
    for axis in range(3):
        for step in (-1, 1):
            full &= np.roll(occ, step, axis=axis)[1:-1, 1:-1, 1:-1]
    return np.argwhere(inner & ~full)


@torch.no_grad()
def surface_depth(volume: Volume, camera: Camera, surface: np.ndarray | None = None) -> np.ndarray:
    """``(H, W)`` float32 depth (along the optical axis, metres) of the volume's
    first surface seen by ``camera``, inf where no voxel projects.

    Each surface voxel (``surface (M, 3)`` indices, default
    :func:`surface_voxels`) is splatted as a disc of its projected radius at the
    depth of its front face (:func:`splat_depth`).
    """
    surface = surface_voxels(volume) if surface is None else surface
    return splat_depth(volume.centres(surface), 0.5 * volume.voxel, camera)


@torch.no_grad()
def splat_depth(centres: np.ndarray, half: float, camera: Camera) -> np.ndarray:
    """``(H, W)`` float32 nearest depth (metres, along the optical axis) of cubes
    of half-edge ``half`` (metres) at ``centres (M, 3)`` seen by ``camera``, each
    splatted as a disc of its projected half-edge at the depth of its front
    face; inf where none projects."""
    h, w = camera.height, camera.width
    depth = torch.full((h * w,), float("inf"))
    if not len(centres):
        return depth.reshape(h, w).numpy()
    pts = torch.as_tensor(np.asarray(centres), dtype=torch.float32)
    uv, z = project(pts, camera)
    ok = z > 1e-6
    uv, z = uv[ok], z[ok]
    radius = float(camera.K[0, 0]) * half / z
    reach = int(math.ceil(float(radius.max()))) if len(z) else 0
    front = z - half
    for du in range(-reach, reach + 1):
        for dv in range(-reach, reach + 1):
            near = (du * du + dv * dv) <= (radius + 0.5) ** 2
            if not near.any():
                continue
            shifted = uv[near] + torch.tensor([du, dv], dtype=uv.dtype)
            pix, inside = _pixels(shifted, h, w)
            depth.scatter_reduce_(0, pix[inside], front[near][inside], "amin")
    return depth.reshape(h, w).numpy()


def mask_agreement(
    views: list[ViewData], hull_depths: list[np.ndarray], voxel: float
) -> np.ndarray:
    """``(V,)`` how well each view's hair mask agrees with the others: the IoU
    of the mask and the hull's silhouette in that view, the hull being the
    volume carved by every view (:func:`carve`) and its silhouette the pixels
    where its first surface (``hull_depths``, :func:`surface_depth`) is in
    front of the head (behind it the mask cannot show hair).

    A mask that the other views contradict -- a wrong mask, a bumped camera --
    scores far below the rest: ``k`` lets the hull keep what it leaves out,
    and the others carve away what it adds. A correct mask scores below 1
    where the hull is fatter than the hair (its concavities), by an amount
    that varies from view to view (0.67-0.89 on the bench's harolongo, a
    wrong mask 0.41: ``benchmarks/VIEW_WEIGHTS.md``)."""
    if len(views) != len(hull_depths):
        raise GroomfitError(f"{len(views)} views but {len(hull_depths)} hull depth maps")
    out = np.zeros(len(views))
    for i, (view, depth) in enumerate(zip(views, hull_depths, strict=True)):
        if depth.shape != view.mask.shape:
            raise GroomfitError(f"view {i}: hull depth {depth.shape}, mask {view.mask.shape}")
        silhouette = np.isfinite(depth) & (depth < view.head_depth + voxel)
        union = int((silhouette | view.mask).sum())
        out[i] = (silhouette & view.mask).sum() / union if union else 0.0
    return out
