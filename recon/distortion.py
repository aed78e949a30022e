"""Lens distortion of COLMAP's camera models: differentiable projection in torch,
and the maps that resample a distorted photo to a pinhole camera.

Every COLMAP perspective model projects a camera-space point ``(x, y, z)`` the
same way: normalise to ``(x/z, y/z)``, apply the model's distortion (fisheye
models first map the normalised radius ``r`` to the angle ``atan(r)``), then
multiply by the focal lengths and add the principal point. :func:`distort` is
the middle step, written after COLMAP's ``src/colmap/sensor/models.h`` (same
formulas, same parameter order, same small-angle branches of FOV);
:func:`project` puts the three steps together in groomfit's pixel convention
(pixel centres at integers, SPEC §2), so it equals COLMAP's ``img_from_cam``
minus half a pixel. It is groomfit's one projection: the fit, the report
and the synthetic-capture renderer all use it.
kornia does not replace it: its distortion models (OpenCV's
radial-tangential/thin-prism, Kannala-Brandt) miss COLMAP's FOV, division,
EUCM and thin-prism fisheye models, and its pinhole ``project_points``
multiplies by ``1/z`` where this divides by ``z`` (on the demo capture 8 % of
the pixel coordinates change, by up to 3e-5 px in float32). Its
``project_points_z1`` is the same division, but inf at ``z = 0`` where this
keeps ``|z| >= 1e-9``: not worth a kornia call for one ``/``.

:func:`undistortion_maps` builds ``cv2.remap`` maps from pycolmap's own
``cam_from_img`` / ``img_from_cam``, so undistortion works for every model
pycolmap knows, including those :func:`project` does not.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from prior import GroomfitError
from recon.camera import Camera, from_pycolmap, to_pycolmap

__all__ = [
    "SUPPORTED_MODELS",
    "PINHOLE_MODELS",
    "distort",
    "project",
    "undistortion_maps",
    "pycolmap_undistortion_maps",
]

# model name -> number of distortion parameters distort() expects.
_NUM_PARAMS = {
    "SIMPLE_PINHOLE": 0,
    "PINHOLE": 0,
    "SIMPLE_RADIAL": 1,
    "RADIAL": 2,
    "OPENCV": 4,
    "FULL_OPENCV": 8,
    "FOV": 1,
    "SIMPLE_RADIAL_FISHEYE": 1,
    "RADIAL_FISHEYE": 2,
    "OPENCV_FISHEYE": 4,
    "THIN_PRISM_FISHEYE": 8,
    "RAD_TAN_THIN_PRISM_FISHEYE": 12,
    "SIMPLE_FISHEYE": 0,
    "FISHEYE": 0,
    "SIMPLE_DIVISION": 1,
    "DIVISION": 1,
    "EUCM": 2,
}

SUPPORTED_MODELS: tuple[str, ...] = tuple(_NUM_PARAMS)
"""COLMAP camera models :func:`distort` and :func:`project` implement."""

PINHOLE_MODELS: tuple[str, ...] = ("SIMPLE_PINHOLE", "PINHOLE")
"""The models without lens distortion (an undistorted capture's)."""

# Below this squared normalised radius the fisheye angle uses its Taylor series
# (atan(r)/r = 1 - r^2/3 + r^4/5), which keeps gradients finite on the axis.
_SMALL_R2 = 1e-8


def _fisheye_from_normal(xy: torch.Tensor) -> torch.Tensor:
    """Normalised coordinates -> equidistant fisheye coordinates ``xy * atan(r)/r``."""
    r2 = (xy * xy).sum(-1, keepdim=True)
    r = torch.sqrt(r2.clamp(min=_SMALL_R2))
    factor = torch.where(r2 > _SMALL_R2, torch.atan(r) / r, 1 - r2 / 3 + r2 * r2 / 5)
    return xy * factor


def _radial_tangential(
    xy: torch.Tensor, radial: torch.Tensor, p1, p2, r2: torch.Tensor
) -> torch.Tensor:
    """``xy * radial`` plus OpenCV's tangential terms (``radial`` includes the 1)."""
    u, v = xy[..., 0], xy[..., 1]
    uv = u * v
    du = u * radial + 2 * p1 * uv + p2 * (r2 + 2 * u * u)
    dv = v * radial + 2 * p2 * uv + p1 * (r2 + 2 * v * v)
    return torch.stack([du, dv], dim=-1)


def _fov(xy: torch.Tensor, omega: float) -> torch.Tensor:
    # COLMAP's FOVCameraModel::Distortion, including its two series branches.
    eps = 1e-4
    r2 = (xy * xy).sum(-1, keepdim=True)
    omega2 = omega * omega
    if omega2 < eps:
        factor = omega2 * r2 / 3 - omega2 / 12 + 1
    else:
        tan_half = math.tan(omega / 2)
        small = -2 * tan_half * (4 * r2 * tan_half * tan_half - 3) / (3 * omega)
        r = torch.sqrt(r2.clamp(min=eps))
        large = torch.atan(r * 2 * tan_half) / (r * omega)
        factor = torch.where(r2 < eps, small, large)
    return xy * factor


def distort(xy: torch.Tensor, model: str, dist: Sequence[float]) -> torch.Tensor:
    """Apply a COLMAP model's distortion to normalised camera coordinates.

    Args:
        xy: ``(..., 2)`` normalised coordinates ``(x/z, y/z)``.
        model: COLMAP model name (one of :data:`SUPPORTED_MODELS`).
        dist: the model's extra parameters in COLMAP order (after focal lengths
            and principal point).

    Returns:
        ``(..., 2)`` distorted normalised coordinates: pixel = focal * these +
        principal point. Differentiable in ``xy``.
    """
    if model not in _NUM_PARAMS:
        raise GroomfitError(
            f"projection with the {model} camera model is not implemented; "
            "load the capture with undistort=True"
        )
    k = [float(d) for d in dist]
    if len(k) != _NUM_PARAMS[model]:
        raise GroomfitError(
            f"camera model {model} takes {_NUM_PARAMS[model]} distortion parameters, got {len(k)}"
        )
    if model in PINHOLE_MODELS:
        return xy
    r2 = (xy * xy).sum(-1, keepdim=True)
    if model == "SIMPLE_RADIAL":
        return xy * (1 + k[0] * r2)
    if model == "RADIAL":
        return xy * (1 + k[0] * r2 + k[1] * r2 * r2)
    if model == "OPENCV":
        k1, k2, p1, p2 = k
        radial = (1 + k1 * r2 + k2 * r2 * r2)[..., 0]
        return _radial_tangential(xy, radial, p1, p2, r2[..., 0])
    if model == "FULL_OPENCV":
        k1, k2, p1, p2, k3, k4, k5, k6 = k
        r4 = r2 * r2
        r6 = r4 * r2
        radial = ((1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6))[..., 0]
        return _radial_tangential(xy, radial, p1, p2, r2[..., 0])
    if model == "FOV":
        return _fov(xy, k[0])
    if model in ("SIMPLE_DIVISION", "DIVISION"):
        # closed form of the division model's projection: xy * 2 / (1 + sqrt(1 - 4 k r^2));
        # beyond the model's valid radius (negative discriminant) the value is clamped.
        disc = (1 - 4 * k[0] * r2).clamp(min=1e-12)
        return xy * (2 / (1 + torch.sqrt(disc)))
    if model == "EUCM":
        alpha, beta = k
        return xy / (alpha * torch.sqrt(beta * r2 + 1) + (1 - alpha))
    # fisheye models: distortion acts on the equidistant coordinates
    th = _fisheye_from_normal(xy)
    t2 = (th * th).sum(-1, keepdim=True)
    if model in ("SIMPLE_FISHEYE", "FISHEYE"):
        return th
    if model == "SIMPLE_RADIAL_FISHEYE":
        return th * (1 + k[0] * t2)
    if model == "RADIAL_FISHEYE":
        return th * (1 + k[0] * t2 + k[1] * t2 * t2)
    if model == "OPENCV_FISHEYE":
        k1, k2, k3, k4 = k
        return th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    if model == "THIN_PRISM_FISHEYE":
        k1, k2, p1, p2, k3, k4, sx1, sy1 = k
        t2_ = t2[..., 0]
        radial = 1 + t2_ * (k1 + t2_ * (k2 + t2_ * (k3 + t2_ * k4)))
        out = _radial_tangential(th, radial, p1, p2, t2_)
        return out + torch.stack([sx1 * t2_, sy1 * t2_], dim=-1)
    # RAD_TAN_THIN_PRISM_FISHEYE (Aria's Fisheye624)
    radial = torch.ones_like(t2)
    power = torch.ones_like(t2)
    for c in k[:6]:
        power = power * t2
        radial = radial + c * power
    p0, p1, s0, s1, s2, s3 = k[6:]
    xy_r = th * radial
    x, y = xy_r[..., 0], xy_r[..., 1]
    rr2 = x * x + y * y
    rr4 = rr2 * rr2
    dx = 2 * p1 * x * y + p0 * (rr2 + 2 * x * x) + s0 * rr2 + s1 * rr4
    dy = 2 * p0 * x * y + p1 * (rr2 + 2 * y * y) + s2 * rr2 + s3 * rr4
    return xy_r + torch.stack([dx, dy], dim=-1)


def project(points: torch.Tensor, camera: Camera) -> tuple[torch.Tensor, torch.Tensor]:
    """Project world points into ``camera`` with its lens distortion, differentiably.

    Args:
        points: ``(..., 3)`` world points (float32 or float64, any device).
        camera: the view; any model in :data:`SUPPORTED_MODELS`.

    Returns:
        ``uv (..., 2)`` pixels (centres at integers) and ``depth (...)`` along the
        optical axis. Points with depth <= 0 are behind the camera and their uv are
        not meaningful (COLMAP rejects them).
    """
    if points.shape[-1] != 3:
        raise ValueError(f"points must be (..., 3), got {tuple(points.shape)}")
    if camera.model not in _NUM_PARAMS:
        raise GroomfitError(
            f"camera {camera.name!r}: projection with the {camera.model} camera model is not "
            "implemented; load the capture with undistort=True"
        )
    dtype, device = points.dtype, points.device
    R = torch.as_tensor(camera.R, dtype=dtype, device=device)
    t = torch.as_tensor(camera.t, dtype=dtype, device=device)
    cam = points @ R.T + t
    z = cam[..., 2]
    zs = torch.where(z.abs() < 1e-9, torch.full_like(z, 1e-9), z)
    xy = cam[..., :2] / zs[..., None]
    xy = distort(xy, camera.model, camera.dist)
    K = camera.K
    u = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
    v = K[1, 1] * xy[..., 1] + K[1, 2]
    return torch.stack([u, v], dim=-1), z


def pycolmap_undistortion_maps(cam):
    """The pinhole twin of a ``pycolmap.Camera`` and the maps that resample to it.

    The pinhole camera has the same size, focal lengths and principal point (a
    single-focal model gets ``fx = fy = f``); only the distortion is removed, so
    strongly distorted (fisheye) photos lose their outer field of view.

    Returns:
        ``(pinhole, map_x, map_y)``: a ``pycolmap.Camera`` of model PINHOLE and
        two ``(H, W)`` float32 arrays; ``cv2.remap(distorted, map_x, map_y, ...)``
        gives the undistorted image. Map values are groomfit pixels (centres at
        integers) of the distorted image; pixels whose ray the model cannot
        project are set to -1 (outside the image).
    """
    import pycolmap

    model = cam.model.name if hasattr(cam.model, "name") else str(cam.model)
    if model == "EQUIRECTANGULAR" or model not in _NUM_PARAMS:
        raise GroomfitError(f"camera model {model} cannot be undistorted to a pinhole camera")
    pinhole = pycolmap.Camera(
        model="PINHOLE",
        width=cam.width,
        height=cam.height,
        params=[
            cam.focal_length_x,
            cam.focal_length_y,
            cam.principal_point_x,
            cam.principal_point_y,
        ],
    )
    h, w = int(cam.height), int(cam.width)
    map_x = np.empty((h, w), np.float32)
    map_y = np.empty((h, w), np.float32)
    xs = np.arange(w, dtype=np.float64) + 0.5  # COLMAP pixel coordinates
    step = max(1, 2**20 // max(w, 1))  # rows per chunk: bounded memory for big photos
    for r0 in range(0, h, step):
        r1 = min(h, r0 + step)
        gx, gy = np.meshgrid(xs, np.arange(r0, r1, dtype=np.float64) + 0.5)
        rays = pinhole.cam_from_img(np.stack([gx.ravel(), gy.ravel()], axis=1))
        rays = np.concatenate([rays, np.ones((len(rays), 1))], axis=1)
        src = cam.img_from_cam(rays) - 0.5
        src[~np.isfinite(src).all(axis=1)] = -1.0
        map_x[r0:r1] = src[:, 0].reshape(r1 - r0, w)
        map_y[r0:r1] = src[:, 1].reshape(r1 - r0, w)
    return pinhole, map_x, map_y


def undistortion_maps(camera: Camera) -> tuple[Camera, np.ndarray, np.ndarray]:
    """:func:`pycolmap_undistortion_maps` for a groomfit :class:`Camera`.

    Returns:
        ``(pinhole, map_x (H, W), map_y (H, W))``: the PINHOLE camera with the
        same pose, size, focal lengths and principal point, and float32 maps for
        ``cv2.remap`` (distorted-image pixels, centres at integers).
    """
    import pycolmap

    pin, map_x, map_y = pycolmap_undistortion_maps(to_pycolmap(camera, 1))
    pose = pycolmap.Rigid3d(pycolmap.Rotation3d(camera.R), camera.t)
    pinhole = from_pycolmap(pin, camera.name, pose)
    # keep the exact pose (the quaternion round trip can move R by ~1e-16)
    pinhole = Camera(pinhole.name, pinhole.K, camera.R, camera.t, camera.height, camera.width)
    return pinhole, map_x, map_y
