"""Calibrated cameras in groomfit's convention, and their COLMAP form.

Convention (SPEC §2, OpenCV): a world point ``X`` maps to camera coordinates
``x_cam = R @ X + t`` (``R (3, 3)`` world-to-camera, ``t (3,)``), +z looks into
the scene, +x right, +y down; pixels are ``u = fx * x/z + cx``,
``v = fy * y/z + cy`` with pixel *centres* at integer coordinates, so the
top-left pixel covers ``[-0.5, 0.5]^2``. Image size is ``(height, width)``.
The projection itself, lens distortion included, is
:func:`recon.distortion.project` (the only one in groomfit).

COLMAP puts the centre of the top-left pixel at (0.5, 0.5) instead. Every
conversion to or from COLMAP goes through :func:`to_pycolmap` /
:func:`from_pycolmap`, which shift the principal point by half a pixel; nothing
else in groomfit needs to know.

Distortion is kept as COLMAP's model name plus its extra parameters (the ones
after focal lengths and principal point, in COLMAP's order); ``PINHOLE`` has
none.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from prior import GroomfitError

__all__ = [
    "Camera",
    "MODEL_LAYOUT",
    "look_at",
    "orbit_cameras",
    "to_pycolmap",
    "from_pycolmap",
    "write_colmap",
]

# COLMAP parameter layout: (number of focal values, number of extra params).
# Focal values: 1 = shared f, 2 = fx, fy; principal point always follows.
MODEL_LAYOUT = {
    "SIMPLE_PINHOLE": (1, 0),
    "PINHOLE": (2, 0),
    "SIMPLE_RADIAL": (1, 1),
    "RADIAL": (1, 2),
    "OPENCV": (2, 4),
    "OPENCV_FISHEYE": (2, 4),
    "FULL_OPENCV": (2, 8),
    "FOV": (2, 1),
    "SIMPLE_RADIAL_FISHEYE": (1, 1),
    "RADIAL_FISHEYE": (1, 2),
    "THIN_PRISM_FISHEYE": (2, 8),
    "RAD_TAN_THIN_PRISM_FISHEYE": (2, 12),
    "EUCM": (2, 2),
    "SIMPLE_FISHEYE": (1, 0),
    "FISHEYE": (2, 0),
    "SIMPLE_DIVISION": (1, 1),
    "DIVISION": (2, 1),
}


@dataclass(frozen=True)
class Camera:
    """One calibrated view.

    Attributes:
        name: image file name (the stem pairs image and mask).
        K: ``(3, 3)`` intrinsics, pixel centres at integers (float64).
        R: ``(3, 3)`` world-to-camera rotation.
        t: ``(3,)`` world-to-camera translation (world units, metres by default).
        height, width: image size in pixels.
        model: COLMAP camera model name; the distortion it implies.
        dist: that model's extra parameters in COLMAP order (empty for pinhole).
    """

    name: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    height: int
    width: int
    model: str = "PINHOLE"
    dist: tuple[float, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        R = np.asarray(self.R, dtype=np.float64)
        t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or R.shape != (3, 3) or t.shape != (3,):
            raise GroomfitError(
                f"camera {self.name!r}: expected K (3, 3), R (3, 3), t (3,), got "
                f"{K.shape}, {R.shape}, {t.shape}"
            )
        if not (np.isfinite(K).all() and np.isfinite(R).all() and np.isfinite(t).all()):
            raise GroomfitError(f"camera {self.name!r}: pose or intrinsics are not finite")
        if abs(np.linalg.det(R) - 1.0) > 1e-3 or not np.allclose(R @ R.T, np.eye(3), atol=1e-3):
            raise GroomfitError(f"camera {self.name!r}: R is not a rotation matrix")
        if self.model not in MODEL_LAYOUT:
            raise GroomfitError(f"camera {self.name!r}: unknown camera model {self.model!r}")
        if len(self.dist) != MODEL_LAYOUT[self.model][1]:
            raise GroomfitError(
                f"camera {self.name!r}: model {self.model} takes "
                f"{MODEL_LAYOUT[self.model][1]} distortion parameters, got {len(self.dist)}"
            )
        if self.height <= 0 or self.width <= 0:
            raise GroomfitError(f"camera {self.name!r}: bad image size {self.height}x{self.width}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "dist", tuple(float(d) for d in self.dist))

    @property
    def stem(self) -> str:
        return self.name.rsplit("/", 1)[-1].rsplit(".", 1)[0]

    @property
    def center(self) -> np.ndarray:
        """``(3,)`` camera centre in world coordinates."""
        return -self.R.T @ self.t

    @property
    def size(self) -> tuple[int, int]:
        """``(height, width)``."""
        return (self.height, self.width)

    @property
    def is_pinhole(self) -> bool:
        return not any(self.dist) and self.model in ("PINHOLE", "SIMPLE_PINHOLE")

    def world_to_camera(self) -> np.ndarray:
        """``(4, 4)`` world-to-camera matrix."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    def transformed(self, sim: np.ndarray) -> Camera:
        """This camera seen from a world moved by the ``(4, 4)`` similarity
        ``X' = s R_s X + t_s``: returns the camera of the new world (metric
        depths scale by ``s``)."""
        sim = np.asarray(sim, dtype=np.float64)
        s = np.cbrt(np.linalg.det(sim[:3, :3]))
        Rs = sim[:3, :3] / s
        R = self.R @ Rs.T
        t = s * self.t - R @ sim[:3, 3]
        return replace(self, R=R, t=t)

    def scaled(self, factor: float) -> Camera:
        """The same camera for an image resized by ``factor`` (see :meth:`resized`)."""
        return self.resized(max(1, round(self.height * factor)), max(1, round(self.width * factor)))

    def resized(self, height: int, width: int) -> Camera:
        """The same camera for the image resized to ``height x width``; each axis
        scales by its own exact factor and pixel centres stay at integers."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        K[0, 2] = (self.K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * sy - 0.5
        return replace(self, K=K, height=int(height), width=int(width))


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``(R, t)`` of a camera at ``eye`` looking at ``target``
    with world ``up`` pointing up in the image (image +y is down)."""
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(right) < 1e-9:
        raise GroomfitError("look_at: the view direction is parallel to up")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    return R, -R @ eye


def orbit_cameras(
    views: int,
    size: int,
    *,
    target=(0.0, 0.02, 0.0),
    distance: float = 0.75,
    elevations_deg=(-10.0, 20.0, 50.0),
    fov_deg: float = 30.0,
    seed: int = 0,
) -> list[Camera]:
    """``views`` square pinhole cameras on rings around ``target``.

    Views are spread over the elevation rings (degrees above the horizontal
    plane, round-robin) with azimuths evenly spaced on each ring and offset
    between rings so no two views line up; ``seed`` jitters the azimuths by up
    to a quarter step. Azimuth 0 looks at the face (camera on +z).
    """
    if views < 1 or size < 8:
        raise GroomfitError(f"need views >= 1 and size >= 8, got {views} and {size}")
    rng = np.random.default_rng(seed)
    f = 0.5 * size / np.tan(np.radians(fov_deg) / 2)
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    rings = [[] for _ in elevations_deg]
    for i in range(views):
        rings[i % len(elevations_deg)].append(i)
    cameras: list[Camera | None] = [None] * views
    target = np.asarray(target, dtype=np.float64)
    for r, (elev, members) in enumerate(zip(elevations_deg, rings, strict=True)):
        n = len(members)
        for j, i in enumerate(members):
            step = 2 * np.pi / max(n, 1)
            az = step * (j + r / len(elevations_deg)) + rng.uniform(-0.25, 0.25) * step
            el = np.radians(elev)
            eye = target + distance * np.array(
                [np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)]
            )
            R, t = look_at(eye, target)
            cameras[i] = Camera(f"view_{i:03d}.png", K, R, t, size, size)
    return cameras  # type: ignore[return-value]


def to_pycolmap(camera: Camera, camera_id: int):
    """``pycolmap.Camera`` for ``camera`` (principal point moved to COLMAP's
    half-pixel convention)."""
    import pycolmap

    nf, _ = MODEL_LAYOUT[camera.model]
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    cx, cy = camera.K[0, 2] + 0.5, camera.K[1, 2] + 0.5
    focal = [fx] if nf == 1 else [fx, fy]
    params = [*focal, cx, cy, *camera.dist]
    return pycolmap.Camera(
        camera_id=camera_id,
        model=camera.model,
        width=camera.width,
        height=camera.height,
        params=params,
    )


def from_pycolmap(cam, name: str, cam_from_world) -> Camera:
    """A :class:`Camera` from a ``pycolmap.Camera`` and its ``Rigid3d`` pose."""
    model = cam.model.name if hasattr(cam.model, "name") else str(cam.model)
    if model not in MODEL_LAYOUT:
        raise GroomfitError(f"image {name!r}: unsupported COLMAP camera model {model}")
    nf, ne = MODEL_LAYOUT[model]
    p = np.asarray(cam.params, dtype=np.float64)
    fx = p[0]
    fy = p[1] if nf == 2 else p[0]
    cx, cy = p[nf] - 0.5, p[nf + 1] - 0.5
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    m = np.asarray(cam_from_world.matrix(), dtype=np.float64)
    return Camera(
        name,
        K,
        m[:, :3],
        m[:, 3],
        int(cam.height),
        int(cam.width),
        model,
        tuple(p[nf + 2 : nf + 2 + ne]),
    )


def write_colmap(
    cameras: list[Camera],
    folder,
    *,
    points: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    text: bool = False,
) -> None:
    """Write ``cameras`` (one COLMAP camera and image each) as a COLMAP model.

    Args:
        cameras: the views; ``name`` becomes the image name.
        folder: output folder (created), e.g. ``capture/sparse/0``.
        points: optional ``(P, 3)`` sparse points (no tracks) for alignment.
        colors: optional ``(P, 3)`` uint8 colours of those points.
        text: write ``.txt`` files instead of ``.bin``.
    """
    import pathlib

    import pycolmap

    rec = pycolmap.Reconstruction()
    for i, c in enumerate(cameras, start=1):
        rec.add_camera_with_trivial_rig(to_pycolmap(c, i))
        image = pycolmap.Image(image_id=i, name=c.name, camera_id=i)
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(c.R), c.t)
        rec.add_image_with_trivial_frame(image, pose)
    if points is not None:
        points = np.asarray(points, dtype=np.float64)
        cols = (
            np.full((len(points), 3), 128, np.uint8)
            if colors is None
            else np.asarray(colors, np.uint8)
        )
        for p, col in zip(points, cols, strict=True):
            rec.add_point3D(p, pycolmap.Track(), col)
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if text:
        rec.write_text(str(folder))
    else:
        rec.write(str(folder))
