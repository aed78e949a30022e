"""nerfstudio / instant-ngp ``transforms.json`` camera source.

``transform_matrix`` (4x4 or 3x4) is camera-to-world with OpenGL/Blender
camera axes (+x right, +y up, looking down -z); it is converted to OpenCV
world-to-camera (``R = (C2W @ diag(1, -1, -1))^T``). Intrinsics are read from
the top level and overridden per frame: ``fl_x``, ``fl_y`` (or instant-ngp's
``camera_angle_x/y``: ``f = 0.5 * w / tan(angle / 2)``; ``fl_y`` defaults to
``fl_x``), ``cx``, ``cy`` (default ``w/2``, ``h/2``), ``w``, ``h`` (default:
the image size), ``k1 k2 k3 k4 p1 p2``. Both tools put pixel centres at
half-integers (nerfstudio casts rays through ``pixel + 0.5``, its documented
"ray through the pixel centre"; instant-ngp's ``colmap2nerf`` copies COLMAP's
``cx`` unchanged), i.e. COLMAP's convention, so groomfit's ``cx`` is the
file's ``cx - 0.5``. ``camera_model`` OPENCV (the default; also PINHOLE,
SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL, PERSPECTIVE) becomes COLMAP PINHOLE,
OPENCV or, with ``k3``, FULL_OPENCV (a nonzero ``k4`` is refused: COLMAP has
no such perspective model); OPENCV_FISHEYE (or instant-ngp's
``"is_fisheye": true``) becomes OPENCV_FISHEYE with ``k1..k4``. Frames pair
with images by the stem of ``file_path``. A nerfstudio ``ply_file_path``
point cloud becomes ``Capture.points``. instant-ngp's ``scale``/``offset``
are its internal normalisation and are ignored: cameras stay in the file's
world.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from prior import GroomfitError
from recon.capture.common import CameraEntry, check_finite, read_json, view_error
from recon.capture.photos import IMAGE_EXTENSIONS

__all__ = ["transforms_entries"]

_PERSPECTIVE_NAMES = (
    "OPENCV",
    "PINHOLE",
    "SIMPLE_PINHOLE",
    "SIMPLE_RADIAL",
    "RADIAL",
    "PERSPECTIVE",
)
_FISHEYE_NAMES = ("OPENCV_FISHEYE", "FISHEYE")
_INTRINSIC_KEYS = (
    "camera_model", "fl_x", "fl_y", "camera_angle_x", "camera_angle_y", "cx", "cy", "w", "h",
    "k1", "k2", "k3", "k4", "p1", "p2", "is_fisheye",
)  # fmt: skip


def _camera(stem: str, where: str, intr: dict, h: int, w: int):
    """pycolmap camera of a transforms.json frame (COLMAP pixel convention)."""
    import pycolmap

    def num(key, default=None):
        value = intr.get(key, default)
        if value is None:
            return None
        try:
            return float(value)
        except (TypeError, ValueError):
            raise view_error(stem, f"{where}: {key} is not a number ({value!r})") from None

    width = int(num("w", w))
    height = int(num("h", h))
    fx = num("fl_x")
    if fx is None and "camera_angle_x" in intr:
        fx = 0.5 * width / math.tan(0.5 * num("camera_angle_x"))
    fy = num("fl_y")
    if fy is None and "camera_angle_y" in intr:
        fy = 0.5 * height / math.tan(0.5 * num("camera_angle_y"))
    if fx is None and fy is not None:
        fx = fy
    if fx is None:
        raise view_error(stem, f"{where}: no focal length (fl_x or camera_angle_x)")
    fy = fx if fy is None else fy
    cx, cy = num("cx", width / 2), num("cy", height / 2)
    k1, k2, k3, k4, p1, p2 = (num(k, 0.0) for k in ("k1", "k2", "k3", "k4", "p1", "p2"))
    check_finite(stem, where, [fx, fy, cx, cy, k1, k2, k3, k4, p1, p2])
    model = str(intr.get("camera_model") or "OPENCV").upper()
    if intr.get("is_fisheye"):
        model = "OPENCV_FISHEYE"
    if model in _PERSPECTIVE_NAMES:
        if k4:
            raise view_error(
                stem, f"{where}: unsupported camera model: perspective k4 (r^8) has no COLMAP model"
            )
        if not any((k1, k2, k3, p1, p2)):
            cmodel, params = "PINHOLE", [fx, fy, cx, cy]
        elif k3:
            cmodel, params = "FULL_OPENCV", [fx, fy, cx, cy, k1, k2, p1, p2, k3, 0, 0, 0]
        else:
            cmodel, params = "OPENCV", [fx, fy, cx, cy, k1, k2, p1, p2]
    elif model in _FISHEYE_NAMES:
        if p1 or p2:
            raise view_error(
                stem, f"{where}: unsupported camera model: fisheye with tangential p1/p2"
            )
        cmodel, params = "OPENCV_FISHEYE", [fx, fy, cx, cy, k1, k2, k3, k4]
    else:
        raise view_error(stem, f"{where}: unsupported camera model {model}")
    return pycolmap.Camera(model=cmodel, width=width, height=height, params=params)


def _rigid_from_c2w_gl(stem: str, where: str, matrix) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera OpenCV ``R (3, 3)``, ``t (3,)`` of an OpenGL camera-to-world matrix."""
    try:
        c2w = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise view_error(stem, f"{where}: transform_matrix is not a matrix of numbers") from None
    if c2w.shape not in ((4, 4), (3, 4)):
        raise view_error(stem, f"{where}: transform_matrix must be 4x4 or 3x4, got {c2w.shape}")
    check_finite(stem, where, c2w)
    rot = c2w[:3, :3] * np.array([1.0, -1.0, -1.0])  # OpenGL camera axes -> OpenCV
    if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-4) or np.linalg.det(rot) < 0:
        raise view_error(stem, f"{where}: transform_matrix is not a rigid camera-to-world pose")
    u, _, vt = np.linalg.svd(rot)
    rot = u @ vt
    R = rot.T
    return R, -R @ c2w[:3, 3]


def _read_ply_points(path: Path) -> np.ndarray | None:
    from prior.formats.ply import read_elements

    if not path.is_file():
        warnings.warn(f"{path}: point cloud named by ply_file_path not found", stacklevel=3)
        return None
    elements, _ = read_elements(path)
    vertex = elements.get("vertex")
    if vertex is None or not {"x", "y", "z"} <= set(vertex.dtype.names or ()):
        raise GroomfitError(f"{path}: no vertex x, y, z")
    pts = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float64)
    return pts if len(pts) else None


def transforms_entries(path: Path, images: dict[str, Path]):
    """Photos of the frames of the ``transforms.json`` at ``path``.

    Args:
        path: the JSON file.
        images: the capture's photos by stem.

    Returns:
        ``({stem: CameraEntry}, points (P, 3) float64 or None, None)``.
    """
    data = read_json(path)
    frames = data.get("frames")
    if not isinstance(frames, list) or not frames:
        raise GroomfitError(f"{path}: no frames")
    top = {k: data[k] for k in _INTRINSIC_KEYS if k in data}
    entries: dict[str, CameraEntry] = {}
    for i, frame in enumerate(frames):
        if not isinstance(frame, dict) or "file_path" not in frame:
            raise GroomfitError(f"{path}: frame {i} has no file_path")
        fp = Path(str(frame["file_path"]))
        stem = fp.stem if fp.suffix.lower() in IMAGE_EXTENSIONS else fp.name
        where = f"{path.name} frame {i}"
        if stem not in images:
            raise view_error(stem, f"{where} ({fp}) has no file in images/")
        if stem in entries:
            raise view_error(stem, f"{where}: a second frame for the same photo")
        if "transform_matrix" not in frame:
            raise view_error(stem, f"{where}: no transform_matrix")
        R, t = _rigid_from_c2w_gl(stem, where, frame["transform_matrix"])
        intr = {**top, **{k: frame[k] for k in _INTRINSIC_KEYS if k in frame}}

        def build(h, w, stem=stem, where=where, intr=intr, R=R, t=t):
            return _camera(stem, where, intr, h, w), R, t

        entries[stem] = CameraEntry(images[stem], build)
    points = None
    if data.get("ply_file_path"):
        points = _read_ply_points(path.parent / str(data["ply_file_path"]))
    return entries, points, None
