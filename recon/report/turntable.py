"""The report's turntable: the groom (and the head) alone, from cameras
orbiting its centre about the capture's up axis."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from recon.camera import Camera, look_at
from recon.capture import View
from recon.report.figures import draw_strands
from recon.strand_view import head_buffer, project_strands

__all__ = ["turntable"]

_BACKGROUND = (118, 120, 124)  # backdrop, RGB
_SKIN = np.array([214.0, 172.0, 148.0])  # head, RGB
_HAIR = np.array([104.0, 68.0, 42.0])  # hair base colour, RGB


def _world_up(views: Sequence[View]) -> np.ndarray:
    """The capture's up direction: the mean of the cameras' image-up axes."""
    up = np.zeros(3)
    for v in views:
        up -= v.camera.R[1]  # image +y is down
    n = np.linalg.norm(up)
    return up / n if n > 1e-6 else np.array([0.0, 1.0, 0.0])


def _turntable_cameras(pts: np.ndarray, views: Sequence[View], frames: int, size: int):
    """Pinhole cameras orbiting the groom's centre about the capture's up axis,
    10 deg above the horizon, the first one on the side of the first view."""
    flat = pts.reshape(-1, 3).astype(np.float64)
    flat = flat[np.isfinite(flat).all(1)]
    if len(flat) == 0:
        flat = np.zeros((1, 3))
    lo, hi = np.percentile(flat, 1, axis=0), np.percentile(flat, 99, axis=0)
    centre = (lo + hi) / 2
    radius = max(float(np.percentile(np.linalg.norm(flat - centre, axis=1), 99)), 1e-3)
    up = _world_up(views)
    front = (views[0].camera.center - centre) if views else np.array([0.0, 0.0, 1.0])
    front = front - up * (front @ up)
    if np.linalg.norm(front) < 1e-9:
        front = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 0.0, 1.0])
    front /= np.linalg.norm(front)
    side = np.cross(up, front)
    fov = np.radians(30.0)
    f = 0.5 * size / np.tan(fov / 2)
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    distance = 1.12 * radius / np.sin(fov / 2)
    el = np.radians(10.0)
    cams = []
    for k in range(frames):
        az = 2 * np.pi * k / frames
        d = np.cos(az) * front + np.sin(az) * side
        eye = centre + distance * (np.cos(el) * d + np.sin(el) * up)
        R, t = look_at(eye, centre, up)
        cams.append(Camera(f"turntable_{k:02d}.jpg", K, R, t, size, size))
    return cams


def _turntable_frame(pts: np.ndarray, colours: np.ndarray, camera: Camera, head_mesh):
    """The groom (and head) from ``camera`` on a grey backdrop, RGB uint8."""
    h, w = camera.height, camera.width
    rows = np.linspace(1.08, 0.9, h)[:, None, None]
    img = np.asarray(_BACKGROUND, dtype=np.float64)[None, None] * rows * np.ones((1, w, 1))
    head_depth = None
    if head_mesh is not None:
        head_depth, face = head_buffer(head_mesh, camera)
        hit = face >= 0
        if hit.any():
            normals = np.asarray(head_mesh.face_normals, dtype=np.float64)[face[hit]]
            # a light above and behind the camera
            light = -camera.R[2] - 0.6 * camera.R[1] + 0.3 * camera.R[0]
            lam = np.clip(normals @ (light / np.linalg.norm(light)), 0.0, 1.0)
            img[hit] = _SKIN * (0.4 + 0.6 * lam)[:, None]
    proj = project_strands(pts, camera, head_depth=head_depth)
    depth = proj.mean_depth()
    finite = np.isfinite(depth)
    shade = np.ones(len(pts))
    if finite.any():
        lo, hi = depth[finite].min(), depth[finite].max()
        shade = np.where(finite, 1.2 - 0.6 * (depth - lo) / max(hi - lo, 1e-12), 1.0)
    img = np.clip(img, 0, 255).astype(np.uint8)
    return draw_strands(img, proj, color=np.clip(colours * shade[:, None], 0, 255),
                        max_strands=len(pts))  # fmt: skip


def turntable(
    strands: np.ndarray, views: Sequence[View], frames: int, size: int, head_mesh=None
) -> Iterator[tuple[Camera, np.ndarray]]:
    """``frames`` views of the groom alone, each ``size`` x ``size`` pixels.

    Args:
        strands: ``(N, L, 3)`` float32 world points (all drawn: subsample first).
        views: the capture's views (they give the up axis and the first side).
        head_mesh: optional head mesh in the same frame, drawn as shaded skin.

    Yields:
        ``(camera, rgb)``: the frame's camera (its ``name`` is a file name,
        ``turntable_KK.jpg``) and its ``(size, size, 3)`` uint8 RGB image.
    """
    rng = np.random.default_rng(3)
    colours = _HAIR * rng.lognormal(0.0, 0.18, size=(len(strands), 1))
    for cam in _turntable_cameras(strands, views, int(frames), int(size)):
        yield cam, _turntable_frame(strands, colours, cam, head_mesh)
