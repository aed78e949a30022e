"""COLMAP camera source (``sparse/0``, bin or txt).

Read with ``pycolmap.Reconstruction`` (rigs and frames included). Only images
with a pose are used; an image is matched to a file by its name under
``images/``, else by its file stem. Every camera model pycolmap knows is
accepted: the cameras stay pycolmap cameras until :func:`recon.capture.load_capture`
undistorts them with pycolmap's own projection (kornia's distortion models,
radial-tangential and Kannala-Brandt, miss COLMAP's FOV, division, EUCM and
thin-prism fisheye models). The sparse points become ``Capture.points``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prior import GroomfitError
from recon.capture.common import CameraEntry, check_finite, one_line, view_error

__all__ = ["check_text_model", "colmap_dir", "colmap_entries"]


def colmap_dir(folder: Path) -> Path | None:
    """``folder`` if it holds a COLMAP model, or its ``0/`` subfolder if that does."""
    for f in (folder, folder / "0"):
        if any((f / f"cameras.{ext}").is_file() for ext in ("bin", "txt")):
            return f
    return None


def colmap_entries(model: Path, images: dict[str, Path]):
    """Posed photos of the COLMAP model in ``model``.

    Args:
        model: the model folder (``cameras``, ``images``, ``points3D`` files).
        images: the capture's photos by stem.

    Returns:
        ``({stem: CameraEntry}, points (P, 3) float64 or None, None)``.
    """
    import pycolmap

    if not (model / "cameras.bin").is_file():
        check_text_model(model)  # pycolmap's own checks name no camera or image
    try:
        rec = pycolmap.Reconstruction(str(model))
    except Exception as e:  # pycolmap raises assorted errors on bad files
        raise GroomfitError(f"{model}: cannot read the COLMAP model ({one_line(e)})") from None
    by_name = {p.name: p for p in images.values()}
    entries: dict[str, CameraEntry] = {}
    for image in sorted(rec.images.values(), key=lambda im: im.name):
        if not image.has_pose:
            continue
        name = image.name
        path = by_name.get(Path(name).name) or images.get(Path(name).stem)
        if path is None:
            raise view_error(
                Path(name).stem, f"COLMAP image {name!r} has no file in images/ (by name or stem)"
            )
        stem = path.stem
        if stem in entries:
            raise view_error(stem, f"two COLMAP images map to images/{path.name}")
        src = rec.cameras[image.camera_id]
        cam = pycolmap.Camera(  # a copy that does not depend on rec staying alive
            model=src.model, width=src.width, height=src.height, params=list(src.params)
        )
        pose = image.cam_from_world()
        check_finite(stem, f"COLMAP image {name!r}", cam.params, pose.matrix())
        m = np.asarray(pose.matrix(), dtype=np.float64)
        entries[stem] = CameraEntry(path, lambda h, w, cam=cam, m=m: (cam, m[:, :3], m[:, 3]))
    points = None
    if rec.num_points3D():
        points = np.array([p.xyz for p in rec.points3D.values()], dtype=np.float64).reshape(-1, 3)
    return entries, points, None


def check_text_model(model: Path) -> None:
    """One line naming the camera or image for what pycolmap's text reader would
    stop at with a bare check failure: an unknown camera model, a wrong number
    of camera parameters, or a value that is not a finite number in
    ``cameras.txt`` / ``images.txt``."""
    import pycolmap

    known = set(pycolmap.CameraModelId.__members__) - {"INVALID"}
    for fields in _records(model / "cameras.txt"):
        where = f"{model / 'cameras.txt'}: camera {fields[0]}"
        if len(fields) < 4:
            raise GroomfitError(f"{where}: expected ID MODEL WIDTH HEIGHT PARAMS...")
        name = fields[1]
        if name not in known:
            raise GroomfitError(f"{where}: unknown camera model {name!r}; COLMAP's are "
                                f"{', '.join(sorted(known))}")  # fmt: skip
        want = len(pycolmap.Camera.create_from_model_name(1, name, 1.0, 1, 1).params)
        _numbers(where, fields[2:], "width, height and parameters")
        if len(fields) - 4 != want:
            raise GroomfitError(f"{where}: {name} takes {want} parameters, not {len(fields) - 4}")
    images = _records(model / "images.txt")
    for fields in images[::2]:  # each image is two lines: its pose, then its 2D points
        where = f"{model / 'images.txt'}: image {fields[0]}"
        if len(fields) < 10:
            raise GroomfitError(f"{where}: expected ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        _numbers(f"{where} ({' '.join(fields[9:])})", fields[1:8], "pose")


def _records(path: Path) -> list[list[str]]:
    """The lines of a COLMAP text file, split, without comments (every line of
    images.txt counts, an empty 2D-point line included)."""
    if not path.is_file():
        return []
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise GroomfitError(f"{path}: cannot read ({one_line(e)})") from None
    keep_empty = path.name == "images.txt"
    return [ln.split() for ln in lines if not ln.startswith("#") and (ln.strip() or keep_empty)]


def _numbers(where: str, values: list[str], what: str) -> None:
    try:
        ok = all(np.isfinite(float(v)) for v in values)
    except ValueError:
        ok = False
    if not ok:
        raise GroomfitError(f"{where}: its {what} must be finite numbers: {' '.join(values)}")
