"""Capture input: calibrated photos, hair masks and cameras from a folder.

Folder layout::

    CAPTURE/
      images/<stem>.(png|jpg|jpeg)   RGB photos (flat folder; EXIF orientation is ignored)
      masks/<stem>.png               hair masks: 8-bit grey, > 127 = hair; 1-bit or 0/1
                                     PNGs also work (any value > 0 = hair); colour masks
                                     use their brightest channel, or their alpha when the
                                     colour is constant. <name>.png (e.g. photo.jpg.png,
                                     COLMAP's convention) also pairs.
      sparse/0/                      COLMAP model: cameras/images/points3D .bin or .txt
                                     -- or --
      transforms.json                nerfstudio / instant-ngp cameras
                                     -- or --
      cameras.npz                    Neural Haircut / IDR: world_mat_i [, scale_mat_i]
      head_transform.json            optional: {"matrix": [[4 x 4]]}, template head -> capture
      gt/ ...                        optional ground truth of synthetic captures (ignored)

Images and masks pair by file stem. When several camera sources exist, the first
of sparse/0 (or sparse/ itself holding a model), transforms.json, cameras.npz
wins; ``cameras=`` names one explicitly (a COLMAP model folder, a ``.json`` or
a ``.npz`` file, anywhere). Photos without a camera (e.g. images SfM did not
register) are skipped with a warning.

Camera sources and their conventions (all become :class:`recon.camera.Camera`:
OpenCV axes, world-to-camera, pixel centres at integers):

COLMAP (``sparse/0``)
    Read with ``pycolmap.Reconstruction`` (bin or txt, rigs and frames
    included). Only images with a pose are used; an image is matched to a file
    by its name under ``images/``, else by its file stem. Every camera model
    pycolmap knows is accepted. The sparse points become ``Capture.points``.

``transforms.json`` (nerfstudio, instant-ngp)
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

``cameras.npz`` (IDR, NeuS, Neural Haircut)
    ``world_mat_i`` (3x4 or 4x4) is ``K [R | t]`` up to scale and sign; it is
    decomposed with ``cv2.decomposeProjectionMatrix`` (sign fixed so the
    rotation is proper and K has a positive diagonal, K normalised to
    ``K[2, 2] = 1``). Index ``i`` pairs with the i-th photo of ``images/`` in
    sorted order. These tools cast rays through integer pixel coordinates
    ``0 .. W-1``, which is groomfit's convention, so K is used as is. Cameras
    are returned in the ORIGINAL world that ``world_mat`` projects; the
    optional ``scale_mat_i`` (normalised unit sphere -> that world, the same
    for every i) is kept as ``Capture.normalization``.

With ``undistort=True`` (the default) photos of a distorted camera are resampled
(bilinear; masks nearest) to the PINHOLE camera with the same size, focal
lengths and principal point, using pycolmap's own projection, so every model
works. With ``undistort=False`` the views keep their distorted cameras and must
be projected with :func:`recon.distortion.project`. ``max_size`` then shrinks
views whose longer side is larger (area filter; masks resampled and
thresholded at one half).

``head_transform.json`` holds ``{"matrix": [[...], [...], [...], [0, 0, 0, 1]]}``:
the 4x4 similarity ``X_capture = M @ [X_head, 1]`` from the template head frame
to the capture's world (uniform scale allowed), e.g. a manual alignment.

Every problem with the input is a one-line :class:`prior.GroomfitError` that
names the view (``view '<stem>': ...``) or the file.
"""

from __future__ import annotations

import json
import math
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from prior import GroomfitError
from recon.camera import Camera, from_pycolmap
from recon.distortion import SUPPORTED_MODELS, pycolmap_undistortion_maps

__all__ = ["View", "Capture", "load_capture", "IMAGE_EXTENSIONS"]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
_MASK_EXTENSIONS = (".png", ".jpg", ".jpeg")
_PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")


@dataclass
class View:
    """One calibrated photo.

    Attributes:
        camera: its camera (PINHOLE after undistortion).
        image: ``(H, W, 3)`` uint8 RGB.
        mask: ``(H, W)`` bool, True = hair.
        stem: file stem shared by image and mask.
    """

    camera: Camera
    image: np.ndarray
    mask: np.ndarray
    stem: str


@dataclass
class Capture:
    """A loaded capture.

    Attributes:
        views: the views, sorted by stem.
        points: ``(P, 3)`` float64 sparse SfM points in the capture world, or None
            when the camera source has none.
        root: the capture folder.
        head_transform: ``(4, 4)`` template-head -> capture similarity from
            ``head_transform.json``, or None.
        source: where the cameras came from: ``"colmap"``, ``"transforms"`` or
            ``"npz"``.
        auto_masks: True when the masks are the approximate automatic ones.
        normalization: ``(4, 4)`` ``scale_mat`` of a ``cameras.npz`` (unit sphere
            -> capture world), or None.
    """

    views: list[View]
    points: np.ndarray | None
    root: Path
    head_transform: np.ndarray | None = None
    source: str = "colmap"
    auto_masks: bool = False
    normalization: np.ndarray | None = None

    @property
    def cameras(self) -> list[Camera]:
        return [v.camera for v in self.views]

    def __len__(self) -> int:
        return len(self.views)


# A camera source yields, per photo, the image path and a builder that gets the
# photo's (height, width) and returns either a finished Camera (pinhole, no
# resampling) or (pycolmap.Camera, R (3, 3), t (3,)).
@dataclass
class _Entry:
    path: Path
    build: Callable[[int, int], object]


def _view_error(stem: str, problem: str) -> GroomfitError:
    return GroomfitError(f"view {stem!r}: {problem}")


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def _list_images(images_dir: Path) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for p in sorted(images_dir.iterdir()):
        if not p.is_file() or p.name.startswith(".") or p.suffix.lower() not in IMAGE_EXTENSIONS:
            continue
        if p.stem in found:
            raise _view_error(
                p.stem, f"two photos share the stem: {found[p.stem].name} and {p.name}"
            )
        found[p.stem] = p
    return found


def _list_masks(masks_dir: Path, images: dict[str, Path]) -> dict[str, Path]:
    """Masks by image stem; a mask without a photo is an error."""
    by_name = {p.name: s for s, p in images.items()}
    masks: dict[str, Path] = {}
    for p in sorted(masks_dir.iterdir()):
        if not p.is_file() or p.name.startswith(".") or p.suffix.lower() not in _MASK_EXTENSIONS:
            continue
        stem = p.stem if p.stem in images else by_name.get(p.stem)
        if stem is None:
            raise _view_error(
                p.stem, f"mask masks/{p.name} has no photo images/{p.stem}.(png|jpg|jpeg)"
            )
        if stem in masks:
            raise _view_error(stem, f"two masks: masks/{masks[stem].name} and masks/{p.name}")
        masks[stem] = p
    return masks


def _decode(path: Path, stem: str, folder: str, flags: int) -> np.ndarray:
    """``cv2.imdecode`` of ``folder/path.name``, or a one-line error naming the view."""
    try:
        buf = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise _view_error(stem, f"cannot read {folder}/{path.name} ({e.strerror})") from None
    img = cv2.imdecode(buf, flags | cv2.IMREAD_IGNORE_ORIENTATION) if buf.size else None
    if img is None:
        raise _view_error(stem, f"{folder}/{path.name} is not a readable image")
    return img


def _read_image(path: Path, stem: str) -> np.ndarray:
    img = _decode(path, stem, "images", cv2.IMREAD_COLOR)
    return np.ascontiguousarray(img[..., ::-1])


def _read_mask(path: Path, stem: str) -> np.ndarray:
    m = _decode(path, stem, "masks", cv2.IMREAD_UNCHANGED)
    if m.ndim == 3:
        colour = m[..., :3] if m.shape[2] >= 3 else m[..., :1]
        if m.shape[2] in (2, 4) and colour.min() == colour.max():
            m = m[..., -1]  # constant colour: the mask is in the alpha channel
        else:
            m = colour.max(axis=2)
    if m.dtype == np.bool_:
        return m
    top = float(m.max()) if m.size else 0.0
    if top <= 1.0:  # 0/1 masks (bool or 1-bit data stored as 8-bit)
        return m > 0
    half = 32767 if m.dtype == np.uint16 else 127
    return m > half


# ---------------------------------------------------------------- camera sources


def _find_source(root: Path, cameras: Path | None) -> tuple[str, Path]:
    if cameras is not None:
        cameras = Path(cameras)
        if cameras.is_dir():
            return "colmap", _colmap_dir(cameras) or cameras
        if not cameras.is_file():
            raise GroomfitError(f"{cameras}: camera file or COLMAP model folder not found")
        if cameras.suffix.lower() == ".json":
            return "transforms", cameras
        if cameras.suffix.lower() == ".npz":
            return "npz", cameras
        raise GroomfitError(
            f"{cameras}: unknown camera source; give a COLMAP model folder, a transforms.json "
            "or a cameras.npz"
        )
    for folder in (root / "sparse" / "0", root / "sparse"):
        found = _colmap_dir(folder)
        if found is not None:
            return "colmap", found
    if (root / "transforms.json").is_file():
        return "transforms", root / "transforms.json"
    if (root / "cameras.npz").is_file():
        return "npz", root / "cameras.npz"
    raise GroomfitError(
        f"capture {root}: no cameras; expected sparse/0/ (COLMAP), transforms.json or cameras.npz"
    )


def _colmap_dir(folder: Path) -> Path | None:
    """``folder`` if it holds a COLMAP model, or its ``0/`` subfolder if that does."""
    for f in (folder, folder / "0"):
        if any((f / f"cameras.{ext}").is_file() for ext in ("bin", "txt")):
            return f
    return None


def _check_finite(stem: str, what: str, *arrays) -> None:
    for a in arrays:
        if not np.isfinite(np.asarray(a, dtype=np.float64)).all():
            raise _view_error(stem, f"{what} has non-finite (NaN or infinite) pose or intrinsics")


def _colmap_entries(model: Path, images: dict[str, Path]):
    import pycolmap

    try:
        rec = pycolmap.Reconstruction(str(model))
    except Exception as e:  # pycolmap raises assorted errors on bad files
        raise GroomfitError(f"{model}: cannot read the COLMAP model ({_one_line(e)})") from None
    by_name = {p.name: p for p in images.values()}
    entries: dict[str, _Entry] = {}
    for image in sorted(rec.images.values(), key=lambda im: im.name):
        if not image.has_pose:
            continue
        name = image.name
        path = by_name.get(Path(name).name) or images.get(Path(name).stem)
        if path is None:
            raise _view_error(
                Path(name).stem, f"COLMAP image {name!r} has no file in images/ (by name or stem)"
            )
        stem = path.stem
        if stem in entries:
            raise _view_error(stem, f"two COLMAP images map to images/{path.name}")
        src = rec.cameras[image.camera_id]
        cam = pycolmap.Camera(  # a copy that does not depend on rec staying alive
            model=src.model, width=src.width, height=src.height, params=list(src.params)
        )
        pose = image.cam_from_world()
        _check_finite(stem, f"COLMAP image {name!r}", cam.params, pose.matrix())
        m = np.asarray(pose.matrix(), dtype=np.float64)
        entries[stem] = _Entry(path, lambda h, w, cam=cam, m=m: (cam, m[:, :3], m[:, 3]))
    points = None
    if rec.num_points3D():
        points = np.array([p.xyz for p in rec.points3D.values()], dtype=np.float64).reshape(-1, 3)
    return entries, points, None


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise GroomfitError(f"{path}: cannot read ({e.strerror})") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise GroomfitError(f"{path}: not valid JSON ({_one_line(e)})") from None
    if not isinstance(data, dict):
        raise GroomfitError(f"{path}: expected a JSON object")
    return data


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


def _transforms_camera(stem: str, where: str, intr: dict, h: int, w: int):
    """pycolmap camera of a transforms.json frame (COLMAP pixel convention)."""
    import pycolmap

    def num(key, default=None):
        value = intr.get(key, default)
        if value is None:
            return None
        try:
            return float(value)
        except (TypeError, ValueError):
            raise _view_error(stem, f"{where}: {key} is not a number ({value!r})") from None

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
        raise _view_error(stem, f"{where}: no focal length (fl_x or camera_angle_x)")
    fy = fx if fy is None else fy
    cx, cy = num("cx", width / 2), num("cy", height / 2)
    k1, k2, k3, k4, p1, p2 = (num(k, 0.0) for k in ("k1", "k2", "k3", "k4", "p1", "p2"))
    _check_finite(stem, where, [fx, fy, cx, cy, k1, k2, k3, k4, p1, p2])
    model = str(intr.get("camera_model") or "OPENCV").upper()
    if intr.get("is_fisheye"):
        model = "OPENCV_FISHEYE"
    if model in _PERSPECTIVE_NAMES:
        if k4:
            raise _view_error(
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
            raise _view_error(
                stem, f"{where}: unsupported camera model: fisheye with tangential p1/p2"
            )
        cmodel, params = "OPENCV_FISHEYE", [fx, fy, cx, cy, k1, k2, k3, k4]
    else:
        raise _view_error(stem, f"{where}: unsupported camera model {model}")
    return pycolmap.Camera(model=cmodel, width=width, height=height, params=params)


def _rigid_from_c2w_gl(stem: str, where: str, matrix) -> tuple[np.ndarray, np.ndarray]:
    try:
        c2w = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise _view_error(stem, f"{where}: transform_matrix is not a matrix of numbers") from None
    if c2w.shape not in ((4, 4), (3, 4)):
        raise _view_error(stem, f"{where}: transform_matrix must be 4x4 or 3x4, got {c2w.shape}")
    _check_finite(stem, where, c2w)
    rot = c2w[:3, :3] * np.array([1.0, -1.0, -1.0])  # OpenGL camera axes -> OpenCV
    if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-4) or np.linalg.det(rot) < 0:
        raise _view_error(stem, f"{where}: transform_matrix is not a rigid camera-to-world pose")
    u, _, vt = np.linalg.svd(rot)
    rot = u @ vt
    R = rot.T
    return R, -R @ c2w[:3, 3]


def _transforms_entries(path: Path, images: dict[str, Path]):
    data = _read_json(path)
    frames = data.get("frames")
    if not isinstance(frames, list) or not frames:
        raise GroomfitError(f"{path}: no frames")
    top = {k: data[k] for k in _INTRINSIC_KEYS if k in data}
    entries: dict[str, _Entry] = {}
    for i, frame in enumerate(frames):
        if not isinstance(frame, dict) or "file_path" not in frame:
            raise GroomfitError(f"{path}: frame {i} has no file_path")
        fp = Path(str(frame["file_path"]))
        stem = fp.stem if fp.suffix.lower() in IMAGE_EXTENSIONS else fp.name
        where = f"{path.name} frame {i}"
        if stem not in images:
            raise _view_error(stem, f"{where} ({fp}) has no file in images/")
        if stem in entries:
            raise _view_error(stem, f"{where}: a second frame for the same photo")
        if "transform_matrix" not in frame:
            raise _view_error(stem, f"{where}: no transform_matrix")
        R, t = _rigid_from_c2w_gl(stem, where, frame["transform_matrix"])
        intr = {**top, **{k: frame[k] for k in _INTRINSIC_KEYS if k in frame}}

        def build(h, w, stem=stem, where=where, intr=intr, R=R, t=t):
            return _transforms_camera(stem, where, intr, h, w), R, t

        entries[stem] = _Entry(images[stem], build)
    points = None
    if data.get("ply_file_path"):
        points = _read_ply_points(path.parent / str(data["ply_file_path"]))
    return entries, points, None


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


def _decompose_projection(stem: str, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``K (3, 3)`` (K[2, 2] = 1, positive diagonal), proper ``R``, ``t`` of ``P ~ K [R | t]``."""
    if np.linalg.cond(P[:, :3]) > 1e12:
        raise _view_error(stem, "cameras.npz: world_mat is singular (not K [R | t])")
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    K, R, c = cv2.decomposeProjectionMatrix(P)[:3]
    signs = np.diag(np.sign(np.diag(K)))
    K = K @ signs
    R = signs @ R
    K = K / K[2, 2]
    center = c[:3, 0] / c[3, 0]
    return K, R, -R @ center


def _npz_entries(path: Path, images: dict[str, Path]):
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: np.asarray(npz[k]) for k in npz.files}
    except (OSError, ValueError) as e:
        raise GroomfitError(f"{path}: cannot read ({_one_line(e)})") from None
    ids = sorted(int(m.group(1)) for k in data if (m := re.fullmatch(r"world_mat_(\d+)", k)))
    if not ids:
        raise GroomfitError(f"{path}: no world_mat_<i> arrays")
    stems = sorted(images)
    if len(ids) != len(stems):
        raise GroomfitError(
            f"{path}: {len(ids)} world_mat_<i> but images/ has {len(stems)} photos "
            "(they pair by sorted order)"
        )
    entries: dict[str, _Entry] = {}
    normalization = None
    for i, stem in zip(ids, stems, strict=True):
        wm = data[f"world_mat_{i}"].astype(np.float64)
        if wm.shape not in ((3, 4), (4, 4)):
            raise _view_error(
                stem, f"cameras.npz: world_mat_{i} must be 3x4 or 4x4, got {wm.shape}"
            )
        _check_finite(stem, f"cameras.npz world_mat_{i}", wm)
        K, R, t = _decompose_projection(stem, wm[:3, :4])
        _check_finite(stem, f"cameras.npz world_mat_{i}", K, R, t)
        if f"scale_mat_{i}" in data and normalization is None:
            sm = data[f"scale_mat_{i}"].astype(np.float64)
            if sm.shape == (4, 4) and np.isfinite(sm).all():
                normalization = sm
        name = images[stem].name
        entries[stem] = _Entry(
            images[stem], lambda h, w, name=name, K=K, R=R, t=t: Camera(name, K, R, t, h, w)
        )
    return entries, None, normalization


# ---------------------------------------------------------------- per view


def _finish_camera(stem: str, path: Path, built, undistort: bool, cache: dict):
    """(camera, maps or None) from what a source built."""
    import pycolmap

    if isinstance(built, Camera):
        return built, None
    cam, R, t = built
    model = cam.model.name if hasattr(cam.model, "name") else str(cam.model)
    pose = pycolmap.Rigid3d(pycolmap.Rotation3d(R), t)
    name = path.name
    if model in _PINHOLE_MODELS:
        camera = from_pycolmap(cam, name, pose)
        return replace(camera, R=R, t=t), None
    if model not in SUPPORTED_MODELS:
        raise _view_error(stem, f"unsupported camera model {model}")
    if undistort:
        key = (model, int(cam.width), int(cam.height), tuple(cam.params))
        if key not in cache:  # views often share one camera
            if len(cache) >= 4:  # bounded: maps of big photos are large
                cache.pop(next(iter(cache)))
            cache[key] = pycolmap_undistortion_maps(cam)
        pin, map_x, map_y = cache[key]
        camera = from_pycolmap(pin, name, pose)
        return replace(camera, R=R, t=t), (map_x, map_y)
    try:
        camera = from_pycolmap(cam, name, pose)
    except GroomfitError as e:
        raise _view_error(stem, f"{e} (load with undistort=True)") from None
    return replace(camera, R=R, t=t), None


def _read_head_transform(path: Path) -> np.ndarray:
    data = _read_json(path)
    try:
        m = np.asarray(data["matrix"], dtype=np.float64)
    except KeyError:
        raise GroomfitError(f'{path}: expected {{"matrix": [[4 x 4]]}}') from None
    except (TypeError, ValueError):
        raise GroomfitError(f"{path}: matrix is not a 4x4 array of numbers") from None
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise GroomfitError(f"{path}: matrix must be a finite 4x4 array, got shape {m.shape}")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-9):
        raise GroomfitError(f"{path}: the last row of matrix must be [0, 0, 0, 1]")
    a = m[:3, :3]
    det = np.linalg.det(a)
    s2 = np.cbrt(det) ** 2 if det > 0 else 0.0
    if det <= 0 or not np.allclose(a.T @ a, s2 * np.eye(3), atol=1e-4 * max(s2, 1e-12)):
        raise GroomfitError(
            f"{path}: matrix is not a similarity (rotation times a positive uniform scale)"
        )
    return m


def load_capture(
    folder,
    *,
    cameras: Path | None = None,
    undistort: bool = True,
    auto_masks: bool = False,
    max_size: int | None = None,
) -> Capture:
    """Load a capture folder (layout in the module docstring).

    Args:
        folder: the capture folder.
        cameras: an explicit camera source (COLMAP model folder, transforms.json,
            cameras.npz) instead of the one found in ``folder``.
        undistort: resample distorted photos and masks to a pinhole camera.
        auto_masks: when ``masks/`` is missing, estimate approximate hair masks
            (:func:`recon.masks.auto_hair_mask`); a warning says so and
            ``Capture.auto_masks`` is True.
        max_size: shrink views whose longer side exceeds this many pixels.

    Returns:
        the :class:`Capture`, views sorted by stem.
    """
    root = Path(folder)
    if not root.is_dir():
        raise GroomfitError(f"capture {root}: folder not found")
    images_dir = root / "images"
    if not images_dir.is_dir():
        raise GroomfitError(f"capture {root}: no images/ folder")
    images = _list_images(images_dir)
    if not images:
        raise GroomfitError(f"capture {root}: images/ has no .png, .jpg or .jpeg photos")
    if max_size is not None and max_size < 8:
        raise GroomfitError(f"max_size must be at least 8 pixels, got {max_size}")
    masks_dir = root / "masks"
    masks: dict[str, Path] | None = None
    if masks_dir.is_dir():
        masks = _list_masks(masks_dir, images)
    elif not auto_masks:
        raise GroomfitError(
            f"capture {root}: no masks/ folder of hair masks; add one or pass auto_masks=True "
            "(--auto-masks) for approximate automatic masks"
        )

    source, where = _find_source(root, cameras)
    reader = {"colmap": _colmap_entries, "transforms": _transforms_entries, "npz": _npz_entries}
    entries, points, normalization = reader[source](where, images)
    if not entries:
        raise GroomfitError(f"{where}: no posed cameras")
    unposed = sorted(set(images) - set(entries))
    if unposed:
        shown = ", ".join(unposed[:5]) + (" ..." if len(unposed) > 5 else "")
        warnings.warn(
            f"capture {root}: {len(unposed)} photo(s) have no camera and are skipped: {shown}",
            stacklevel=2,
        )
    if masks is not None:
        missing = [s for s in sorted(entries) if s not in masks]
        if missing:
            raise _view_error(
                missing[0],
                f"no mask masks/{missing[0]}.png for images/{entries[missing[0]].path.name}",
            )

    head_transform = None
    if (root / "head_transform.json").is_file():
        head_transform = _read_head_transform(root / "head_transform.json")

    views = []
    maps_cache: dict = {}
    for stem in sorted(entries):
        entry = entries[stem]
        image = _read_image(entry.path, stem)
        h, w = image.shape[:2]
        camera, maps = _finish_camera(stem, entry.path, entry.build(h, w), undistort, maps_cache)
        if camera.size != (h, w):
            raise _view_error(
                stem,
                f"images/{entry.path.name} is {w}x{h} but its camera says "
                f"{camera.width}x{camera.height}",
            )
        mask = None
        if masks is not None:
            mask = _read_mask(masks[stem], stem)
            if mask.shape != (h, w):
                raise _view_error(
                    stem,
                    f"masks/{masks[stem].name} is {mask.shape[1]}x{mask.shape[0]} but "
                    f"images/{entry.path.name} is {w}x{h}",
                )
        if maps is not None:
            image = cv2.remap(image, *maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            if mask is not None:
                mask = cv2.remap(
                    mask.astype(np.uint8), *maps, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT
                ).astype(bool)
        if max_size is not None and max(h, w) > max_size:
            factor = max_size / max(h, w)
            nh, nw = max(1, round(h * factor)), max(1, round(w * factor))
            camera = camera.resized(nh, nw)
            image = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA)
            if mask is not None:
                soft = cv2.resize(mask.astype(np.float32), (nw, nh), interpolation=cv2.INTER_AREA)
                mask = soft > 0.5
        if mask is None:
            from recon.masks import auto_hair_mask

            mask = auto_hair_mask(image)
            if not mask.any():
                raise _view_error(stem, "the automatic hair mask found no hair; provide masks/")
        elif not mask.any():
            raise _view_error(stem, f"mask masks/{masks[stem].name} has no hair pixels")
        views.append(View(camera, image, mask, stem))

    if masks is None:
        warnings.warn(
            f"capture {root}: no masks/ folder; using approximate automatic hair masks "
            "(GrabCut foreground, texture-seeded hair); provide real masks for a good fit",
            stacklevel=2,
        )
    return Capture(
        views=views,
        points=points,
        root=root,
        head_transform=head_transform,
        source=source,
        auto_masks=masks is None,
        normalization=normalization,
    )
