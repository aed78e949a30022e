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

__all__ = ["colmap_dir", "colmap_entries"]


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
