"""Strands seen from one camera: projected points with visibility, and the
strands' own 2D orientation image.

What the per-view metrics (:mod:`recon.metrics.views`) and the report's
figures (:mod:`recon.report`) both look at:

* :func:`project_strands` -- strand points to pixels, depth and visibility
  (in front of the camera, inside the image, not behind the head), by
  :func:`recon.distortion.project`;
* :func:`strand_orientation_image` -- the nearest visible segment per pixel
  (z-buffered with :func:`recon.raster.splat_polylines`) and its undirected
  image angle.

Definitions: a point is *visible* when its depth is > 0, its pixel
``(floor(u + 0.5), floor(v + 0.5))`` lies in the image and, with a head mesh,
it is not more than :data:`HEAD_SLACK` x its depth behind the head's depth at
that pixel (so roots on the scalp count as visible); a segment is drawn when
both of its end points are visible.

Conventions (SPEC §2): world points in metres (the capture frame), cameras in
OpenCV convention with pixel centres at integers, orientation theta in
[0, pi) the undirected angle of a strand from image +x towards +y (down): a
horizontal strand is 0, a vertical one pi/2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from recon.camera import Camera
from recon.distortion import project
from recon.raster import rasterize_triangles, splat_polylines

__all__ = [
    "HEAD_SLACK",
    "ProjectedStrands",
    "as_strand_array",
    "head_buffer",
    "project_strands",
    "strand_orientation_image",
    "strand_subset",
]

HEAD_SLACK = 0.003
"""A point hides behind the head when its depth exceeds the head's depth at its
pixel by more than this fraction (0.3 %: 2.5 mm at 85 cm)."""


@dataclass
class ProjectedStrands:
    """Strands seen from one camera.

    Attributes:
        uv: ``(N, L, 2)`` float32 pixels (u right, v down; centres at integers).
        depth: ``(N, L)`` float32 depth along the optical axis (world units);
            <= 0 behind the camera.
        visible: ``(N, L)`` bool: in front, inside the image, not behind the head.
    """

    uv: np.ndarray
    depth: np.ndarray
    visible: np.ndarray

    def __post_init__(self) -> None:
        uv, depth, vis = np.asarray(self.uv), np.asarray(self.depth), np.asarray(self.visible)
        if uv.ndim != 3 or uv.shape[-1] != 2 or depth.shape != uv.shape[:2]:
            raise ValueError(
                f"expected uv (N, L, 2) and depth (N, L), got {uv.shape} and {depth.shape}"
            )
        if vis.shape != depth.shape:
            raise ValueError(f"visible must be {depth.shape}, got {vis.shape}")
        self.uv, self.depth, self.visible = uv, depth, vis.astype(bool, copy=False)

    def __len__(self) -> int:
        return len(self.uv)

    def subset(self, index) -> ProjectedStrands:
        """The strands ``index`` (an index array or a boolean mask)."""
        return ProjectedStrands(self.uv[index], self.depth[index], self.visible[index])

    def visible_segments(self) -> np.ndarray:
        """``(N, L-1)`` bool: both end points visible."""
        return self.visible[:, :-1] & self.visible[:, 1:]

    def mean_depth(self) -> np.ndarray:
        """``(N,)`` mean depth of each strand's visible points (inf when none)."""
        vis = self.visible
        count = vis.sum(1)
        total = np.where(vis, self.depth, 0.0).sum(1)
        return np.where(count > 0, total / np.maximum(count, 1), np.inf)


def as_strand_array(strands) -> np.ndarray:
    """``(N, L >= 2, 3)`` float32 numpy points from numpy or torch input."""
    if isinstance(strands, torch.Tensor):
        strands = strands.detach().cpu().numpy()
    pts = np.asarray(strands)
    if pts.ndim != 3 or pts.shape[-1] != 3 or pts.shape[1] < 2:
        raise ValueError(f"strands must be (N, L >= 2, 3), got {pts.shape}")
    if pts.dtype.kind not in "fiu":
        raise ValueError(f"strands must be numeric, got {pts.dtype}")
    return np.ascontiguousarray(pts, dtype=np.float32)


def strand_subset(n: int, k: int | None, seed: int) -> np.ndarray:
    """Sorted indices of a seeded random ``k`` of ``n`` strands (all when ``k``
    is None or ``n <= k``)."""
    if k is None or n <= k:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=int(k), replace=False))


def _head_arrays(head_mesh) -> tuple[np.ndarray, np.ndarray]:
    verts = np.asarray(head_mesh.vertices, dtype=np.float64)
    faces = np.asarray(head_mesh.faces, dtype=np.int64)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(
            f"head_mesh must have vertices (V, 3) and faces (F, 3), got {verts.shape}, "
            f"{faces.shape}"
        )
    return verts, faces


def head_buffer(head_mesh, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Depth ``(H, W)`` (inf where empty) and face index ``(H, W)`` (-1) of a
    head mesh (``vertices (V, 3)``, ``faces (F, 3)``; back faces culled when it
    is a closed volume) seen by ``camera``."""
    verts, faces = _head_arrays(head_mesh)
    with torch.no_grad():
        uv, z = project(torch.from_numpy(verts), camera)
    uvz = torch.cat([uv, z[:, None]], dim=1)
    closed = bool(getattr(head_mesh, "is_volume", False))
    depth, face, _ = rasterize_triangles(
        uvz, torch.from_numpy(faces), camera.height, camera.width, cull_backfaces=closed
    )
    return depth.numpy(), face.numpy()


def project_strands(
    strands, camera: Camera, head_mesh=None, *, head_depth: np.ndarray | None = None
) -> ProjectedStrands:
    """Project strands into one camera, with per-point visibility.

    Args:
        strands: ``(N, L, 3)`` world (capture-frame) points, metres; numpy or torch.
        camera: the view (any model :func:`recon.distortion.project` supports).
        head_mesh: optional ``trimesh.Trimesh`` (anything with ``vertices (V, 3)``
            and ``faces (F, 3)``) in the same frame; points behind it are hidden.
        head_depth: instead of ``head_mesh``, its ``(H, W)`` depth from
            :func:`head_buffer` (when the caller needs the buffer too).

    Returns:
        :class:`ProjectedStrands` with ``uv (N, L, 2)`` pixels, ``depth (N, L)``
        and ``visible (N, L)``.
    """
    if head_mesh is not None and head_depth is not None:
        raise ValueError("give head_mesh or head_depth, not both")
    pts = as_strand_array(strands)
    if head_mesh is not None:
        head_depth = head_buffer(head_mesh, camera)[0]
    with torch.no_grad():
        uv, z = project(torch.from_numpy(pts), camera)
    uv, z = uv.numpy(), z.numpy()
    h, w = camera.height, camera.width
    px = np.floor(uv[..., 0] + 0.5)
    py = np.floor(uv[..., 1] + 0.5)
    visible = (z > 0) & np.isfinite(z) & (px >= 0) & (px < w) & (py >= 0) & (py < h)
    if head_depth is not None and visible.any():
        iy, ix = py[visible].astype(np.int64), px[visible].astype(np.int64)
        behind = z[visible] > head_depth[iy, ix] * (1 + HEAD_SLACK)
        visible[visible] = ~behind
    return ProjectedStrands(uv, z, visible)


def strand_orientation_image(
    proj: ProjectedStrands, height: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """The strands' 2D orientation map.

    Visible segments are z-buffered as 1-pixel lines
    (:func:`recon.raster.splat_polylines`: samples at most 0.8 px apart, the
    nearest sample per pixel wins); each covered pixel takes the image angle of
    its winning segment, ``atan2(dv, du)`` folded into [0, pi).

    Args:
        proj: the strands in a camera of this size.
        height, width: image size in pixels.

    Returns:
        ``theta (H, W)`` float32 radians in [0, pi), NaN where no strand is
        drawn, and ``coverage (H, W)`` bool.
    """
    if height < 1 or width < 1:
        raise ValueError(f"bad image size {height}x{width}")
    n, length = proj.depth.shape
    theta = np.full((height, width), np.nan, dtype=np.float32)
    if n == 0 or length < 2:
        return theta, np.zeros((height, width), bool)
    uvz = np.concatenate([proj.uv, proj.depth[..., None]], axis=-1).astype(np.float32)
    uvz[~proj.visible] = np.nan  # segments touching a hidden point are dropped
    win = splat_polylines(torch.from_numpy(uvz), int(height), int(width)).numpy()
    coverage = win >= 0
    seg = win[coverage] // 256
    si, sj = seg // (length - 1), seg % (length - 1)
    d = proj.uv[si, sj + 1].astype(np.float64) - proj.uv[si, sj]
    angle = np.remainder(np.arctan2(d[:, 1], d[:, 0]), np.pi)
    angle[angle >= np.pi] = 0.0  # remainder can round up to pi
    theta[coverage] = angle
    return theta, coverage
