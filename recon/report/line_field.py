"""The geometry stage in the report: per view, the hair volume's outline and
the line field's points this view could have found, over the dimmed photo.

A line point is drawn when it lies in front of the head and at most
``depth_range`` behind the volume's front surface in this view (the depth the
geometry stage searches along a ray, :class:`recon.geometry.GeometryConfig`):
the points of the far side of the hair stay hidden. Each is a short segment
along its tangent, so a wrong direction shows against the photo's strands.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from recon.camera import Camera

__all__ = ["HULL_RGB", "LINES_RGB", "LineField", "line_field_image"]

HULL_RGB = (80, 220, 240)
"""The volume's outline."""
LINES_RGB = (255, 210, 40)
"""The line field's segments."""


@dataclass(frozen=True)
class LineField:
    """The geometry stage's results in the capture frame (metres).

    Attributes:
        points: ``(N, 3)`` line points.
        tangents: ``(N, 3)`` their unit, undirected strand tangents.
        hull: ``(M, 3)`` centres of the volume's surface voxels.
        voxel: the voxels' edge.
        depth_range: how far behind the volume's front surface points are found.
    """

    points: np.ndarray
    tangents: np.ndarray
    hull: np.ndarray
    voxel: float
    depth_range: float

    @classmethod
    def from_geometry(cls, geo, to_capture: np.ndarray, depth_range_mm: float) -> LineField:
        """The :class:`recon.geometry.HairGeometry` ``geo`` (fit frame) moved by the
        affine ``to_capture (4, 4)`` (:func:`recon.geometry.files.export_matrix`)."""
        from recon.geometry.files import to_frame
        from recon.geometry.volume import surface_voxels

        a = np.asarray(to_capture, np.float64)
        scale = float(np.cbrt(abs(np.linalg.det(a[:3, :3]))))
        points, tangents = to_frame(geo.points, geo.tangents, a)
        hull = geo.volume.centres(surface_voxels(geo.volume)) @ a[:3, :3].T + a[:3, 3]
        return cls(points, tangents, hull, geo.volume.voxel * scale, depth_range_mm / 1000 * scale)


def line_field_image(photo: np.ndarray, camera: Camera, field: LineField,
                     head_depth: np.ndarray | None = None, max_points: int = 2000,
                     seed: int = 0) -> tuple[np.ndarray, int]:  # fmt: skip
    """The view's picture of ``field``: the dimmed ``photo (H, W, 3)`` uint8 (the
    ``camera``'s size) with the volume's outline and at most ``max_points`` (a
    seeded subset) of the line points it could have found, in front of the
    head's ``head_depth (H, W)`` (inf where no head).

    Returns:
        the RGB uint8 image and how many line points this view shows (before
        the subset).
    """
    from recon.distortion import project
    from recon.geometry.volume import splat_depth

    h, w = camera.height, camera.width
    if photo.shape != (h, w, 3):
        raise ValueError(f"photo must be ({h}, {w}, 3) for this camera, got {photo.shape}")
    out = np.ascontiguousarray((photo.astype(np.float64) * 0.35).astype(np.uint8))
    front = splat_depth(field.hull, 0.5 * field.voxel, camera)
    inside = np.isfinite(front).astype(np.uint8)
    contours, _ = cv2.findContours(inside, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, HULL_RGB, 1, cv2.LINE_AA)
    if not len(field.points):
        return out, 0
    pts = torch.as_tensor(field.points, dtype=torch.float64)
    uv, z = (a.numpy() for a in project(pts, camera))
    px = np.round(uv).astype(np.int64)
    ok = (z > 1e-6) & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    idx = np.flatnonzero(ok)
    u, v = px[idx, 0], px[idx, 1]
    seen = z[idx] <= front[v, u] + field.depth_range
    if head_depth is not None:
        seen &= z[idx] < head_depth[v, u]
    idx = idx[seen]
    shown = len(idx)
    if shown > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(idx, max_points, replace=False))
    half = 1.5 * field.voxel * torch.as_tensor(field.tangents[idx], dtype=torch.float64)
    a, _ = project(pts[idx] - half, camera)
    b, _ = project(pts[idx] + half, camera)
    lines = np.round(np.stack([a.numpy(), b.numpy()], 1) * 16).astype(np.int32)  # 4 bits
    cv2.polylines(out, list(lines), False, LINES_RGB, 1, cv2.LINE_AA, 4)
    return out, shown
