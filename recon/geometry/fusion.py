"""Geometric consistency of the per-view line points (the fusion step of
multi-view stereo).

Each view finds its points independently, and a ray whose true surface lies
outside the searched stretch (behind a fat part of the hull, say under the
flare of a bob) still returns its best-scoring depth. Such a depth is one
view's accident: the neighbouring views, searching their own rays, put
nothing there. A point is kept when at least ``min_views`` of its
neighbours found a point within ``tolerance`` of its depth at the pixel it
projects to (their depth maps: each found point splatted over its
``stride x stride`` block), as COLMAP's fusion keeps only depths that other
views confirm.
"""

from __future__ import annotations

import torch

from recon.camera import Camera
from recon.distortion import project

__all__ = ["consistent", "depth_map"]


def depth_map(camera: Camera, points: torch.Tensor, stride: int) -> torch.Tensor:
    """``(H, W)`` depth (camera z, metres; inf where none) of ``points (M, 3)``
    found on this camera's rays, each splatted over its ``stride`` block (the
    nearest wins)."""
    h, w = camera.height, camera.width
    depth = torch.full((h * w,), float("inf"))
    if not len(points):
        return depth.reshape(h, w)
    uv, z = project(points, camera)
    base = uv.round().long() - stride // 2
    for du in range(stride):
        for dv in range(stride):
            u, v = base[:, 0] + du, base[:, 1] + dv
            ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            depth.scatter_reduce_(0, (u + w * v)[ok], z[ok], "amin")
    return depth.reshape(h, w)


def consistent(points: torch.Tensor, maps: list[tuple[Camera, torch.Tensor]], tolerance: float,
               min_views: int) -> torch.Tensor:  # fmt: skip
    """``(M,)`` bool: which of ``points (M, 3)`` at least ``min_views`` of the
    ``(camera, depth map)`` pairs confirm (a found depth within ``tolerance``
    metres of the point's own at its pixel)."""
    votes = torch.zeros(len(points), dtype=torch.int64)
    for camera, depth in maps:
        h, w = depth.shape
        uv, z = project(points, camera)
        iu, iv = uv[:, 0].round().long(), uv[:, 1].round().long()
        inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h) & (z > 0)
        d = depth.reshape(-1)[(iu.clamp(0, w - 1) + w * iv.clamp(0, h - 1))]
        votes += (inside & ((d - z).abs() <= tolerance)).long()
    return votes >= min_views
