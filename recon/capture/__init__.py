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
      head_transform.json            optional: {"matrix": [[4 x 4]], "per_axis_scale": [3]},
                                     template head -> capture
      gt/ ...                        optional ground truth of synthetic captures (ignored)

Images and masks pair by file stem. When several camera sources exist, the first
of sparse/0 (or sparse/ itself holding a model), transforms.json, cameras.npz
wins; ``cameras=`` names one explicitly (a COLMAP model folder, a ``.json`` or
a ``.npz`` file, anywhere). Photos without a camera (e.g. images SfM did not
register) are skipped with a warning.

Camera sources, one module each (conventions in their docstrings; all become
:class:`recon.camera.Camera`: OpenCV axes, world-to-camera, pixel centres at
integers): :mod:`recon.capture.colmap` (``sparse/0``, via pycolmap; its sparse
points become ``Capture.points``), :mod:`recon.capture.transforms_json`
(nerfstudio, instant-ngp) and :mod:`recon.capture.cameras_npz` (IDR, NeuS,
Neural Haircut). Photos and masks are read and paired by
:mod:`recon.capture.photos`.

With ``undistort=True`` (the default) photos of a distorted camera are resampled
(bilinear; masks nearest) to the PINHOLE camera with the same size, focal
lengths and principal point, using pycolmap's own projection, so every model
works. With ``undistort=False`` the views keep their distorted cameras and must
be projected with :func:`recon.distortion.project`. ``max_size`` then shrinks
views whose longer side is larger (area filter; masks resampled and
thresholded at one half).

``head_transform.json`` holds ``{"matrix": [[...], [...], [...], [0, 0, 0, 1]]}``
and optionally ``"per_axis_scale": [sx, sy, sz]``: the template head frame ->
capture world map ``X_capture = M @ [D * X_head, 1]`` (``M`` a similarity,
uniform scale allowed; ``D`` a head-frame scale, default ones), e.g. a manual
alignment. It is read by :func:`recon.align.load_head_alignment`, the reader
the reconstruction uses.

Every problem with the input is a one-line :class:`prior.GroomfitError` that
names the view (``view '<stem>': ...``) or the file.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from prior import GroomfitError
from recon.camera import Camera, from_pycolmap
from recon.capture.cameras_npz import npz_entries
from recon.capture.colmap import colmap_dir, colmap_entries
from recon.capture.common import CameraEntry, view_error
from recon.capture.photos import (
    IMAGE_EXTENSIONS,
    list_images,
    list_masks,
    read_image,
    read_mask,
    require_masks,
)
from recon.capture.transforms_json import transforms_entries
from recon.distortion import PINHOLE_MODELS, SUPPORTED_MODELS, pycolmap_undistortion_maps

if TYPE_CHECKING:
    from recon.align import HeadAlignment

__all__ = ["FULL_MASK", "IMAGE_EXTENSIONS", "MIN_VIEWS", "Capture", "View", "load_capture"]

_READERS = {"colmap": colmap_entries, "transforms": transforms_entries, "npz": npz_entries}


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
        head_transform: the template-head -> capture
            :class:`recon.align.HeadAlignment` of ``head_transform.json``
            (per-axis scale included), or None.
        source: where the cameras came from: ``"colmap"``, ``"transforms"`` or
            ``"npz"``.
        auto_masks: True when the masks are the approximate automatic ones.
        normalization: ``(4, 4)`` ``scale_mat`` of a ``cameras.npz`` (unit sphere
            -> capture world), or None.
    """

    views: list[View]
    points: np.ndarray | None
    root: Path
    head_transform: HeadAlignment | None = None
    source: str = "colmap"
    auto_masks: bool = False
    normalization: np.ndarray | None = None

    @property
    def cameras(self) -> list[Camera]:
        return [v.camera for v in self.views]

    def __len__(self) -> int:
        return len(self.views)


def _find_source(root: Path, cameras: Path | None) -> tuple[str, Path]:
    if cameras is not None:
        cameras = Path(cameras)
        if cameras.is_dir():
            return "colmap", colmap_dir(cameras) or cameras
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
        found = colmap_dir(folder)
        if found is not None:
            return "colmap", found
    if (root / "transforms.json").is_file():
        return "transforms", root / "transforms.json"
    if (root / "cameras.npz").is_file():
        return "npz", root / "cameras.npz"
    raise GroomfitError(
        f"capture {root}: no cameras; expected sparse/0/ (COLMAP), transforms.json or cameras.npz"
    )


def _finish_camera(stem: str, path: Path, built, undistort: bool, cache: dict):
    """(camera, maps or None) from what a source built."""
    import pycolmap

    if isinstance(built, Camera):
        return built, None
    cam, R, t = built
    model = cam.model.name if hasattr(cam.model, "name") else str(cam.model)
    pose = pycolmap.Rigid3d(pycolmap.Rotation3d(R), t)
    name = path.name
    if model in PINHOLE_MODELS:
        camera = from_pycolmap(cam, name, pose)
        return replace(camera, R=R, t=t), None
    if model not in SUPPORTED_MODELS:
        raise view_error(stem, f"unsupported camera model {model}")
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
        raise view_error(stem, f"{e} (load with undistort=True)") from None
    return replace(camera, R=R, t=t), None


def _photos_and_masks(
    root: Path, auto_masks: bool, max_size: int | None
) -> tuple[dict[str, Path], dict[str, Path] | None]:
    """Photos by stem and masks by stem (None: no ``masks/``, automatic masks)."""
    if not root.is_dir():
        raise GroomfitError(f"capture {root}: folder not found")
    images_dir = root / "images"
    if not images_dir.is_dir():
        raise GroomfitError(f"capture {root}: no images/ folder")
    images = list_images(images_dir)
    if not images:
        raise GroomfitError(f"capture {root}: images/ has no .png, .jpg or .jpeg photos")
    if max_size is not None and max_size < 8:
        raise GroomfitError(f"max_size must be at least 8 pixels, got {max_size}")
    masks_dir = root / "masks"
    if masks_dir.is_dir():
        return images, list_masks(masks_dir, images)
    if not auto_masks:
        raise GroomfitError(
            f"capture {root}: no masks/ folder of hair masks; add one or pass auto_masks=True "
            "(--auto-masks) for approximate automatic masks"
        )
    return images, None


def _load_view(
    stem: str,
    entry: CameraEntry,
    mask_path: Path | None,
    undistort: bool,
    max_size: int | None,
    maps_cache: dict,
) -> View:
    """Read, check, undistort and shrink one photo and its mask (automatic when
    ``mask_path`` is None)."""
    image = read_image(entry.path, stem)
    h, w = image.shape[:2]
    camera, maps = _finish_camera(stem, entry.path, entry.build(h, w), undistort, maps_cache)
    if camera.size != (h, w):
        raise view_error(
            stem,
            f"images/{entry.path.name} is {w}x{h} but its camera says "
            f"{camera.width}x{camera.height}",
        )
    mask = None
    if mask_path is not None:
        mask = read_mask(mask_path, stem)
        if mask.shape != (h, w):
            raise view_error(
                stem,
                f"masks/{mask_path.name} is {mask.shape[1]}x{mask.shape[0]} but "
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
            raise view_error(stem, "the automatic hair mask found no hair; provide masks/")
    elif not mask.any():
        raise view_error(stem, f"mask masks/{mask_path.name} has no hair pixels")
    return View(camera, image, mask, stem)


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
    images, masks = _photos_and_masks(root, auto_masks, max_size)
    source, where = _find_source(root, cameras)
    entries, points, normalization = _READERS[source](where, images)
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
        require_masks(root / "masks", masks, images, entries)

    head_transform = None
    if (root / "head_transform.json").is_file():
        from recon.align import load_head_alignment  # imports the solver: only when needed

        head_transform = load_head_alignment(root / "head_transform.json")

    maps_cache: dict = {}
    views = []
    for stem in sorted(entries):
        mask_path = None if masks is None else masks[stem]
        views.append(_load_view(stem, entries[stem], mask_path, undistort, max_size, maps_cache))
    if masks is None:
        warnings.warn(
            f"capture {root}: no masks/ folder; using approximate automatic hair masks "
            "(GrabCut foreground, texture-seeded hair); provide real masks for a good fit",
            stacklevel=2,
        )
    _warn_doubtful(root, views)
    return Capture(
        views=views,
        points=points,
        root=root,
        head_transform=head_transform,
        source=source,
        auto_masks=masks is None,
        normalization=normalization,
    )


FULL_MASK = 0.95
"""A hair mask covering more than this fraction of its photo is doubted (a warning)."""

MIN_VIEWS = 4
"""Fewer views than this leave the hair's depth barely constrained (a warning)."""


def _warn_doubtful(root: Path, views: list[View]) -> None:
    """Warnings, not errors: masks that cover nearly the whole photo (an all-white
    mask still gets most of a view's weight in the fit) and very few views."""
    for v in views:
        cover = float(v.mask.mean())
        if cover > FULL_MASK:
            warnings.warn(
                f"view {v.stem!r}: the hair mask covers {cover:.0%} of the photo; "
                "is it a hair mask?",
                stacklevel=3,
            )
    if len(views) < MIN_VIEWS:
        warnings.warn(
            f"capture {root}: {len(views)} view(s); with fewer than {MIN_VIEWS} the depth of "
            "the hair is barely constrained and the fit follows the prior",
            stacklevel=3,
        )
