"""Photos and hair masks of a capture folder, paired by file stem.

``images/<stem>.(png|jpg|jpeg)`` are RGB photos (EXIF orientation ignored);
``masks/<stem>.png`` (or ``<name>.png``, e.g. ``photo.jpg.png``, COLMAP's
convention) are hair masks: 8-bit grey, > 127 = hair; 1-bit or 0/1 PNGs also
work (any value > 0 = hair); colour masks use their brightest channel, or
their alpha when the colour is constant.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from recon.capture.common import view_error

__all__ = [
    "IMAGE_EXTENSIONS",
    "list_images",
    "list_masks",
    "require_masks",
    "read_image",
    "read_mask",
]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
_MASK_EXTENSIONS = (".png", ".jpg", ".jpeg")


def _shown(path: Path) -> str:
    """``folder/name``: how errors show a file (``images/<name>`` in a capture)."""
    return f"{path.parent.name}/{path.name}"


def list_images(images_dir: Path) -> dict[str, Path]:
    """Photos of ``images_dir`` by stem (sorted); two photos with one stem are an error."""
    found: dict[str, Path] = {}
    for p in sorted(images_dir.iterdir()):
        if not p.is_file() or p.name.startswith(".") or p.suffix.lower() not in IMAGE_EXTENSIONS:
            continue
        if p.stem in found:
            raise view_error(
                p.stem,
                f"two photos share the stem: {_shown(found[p.stem])} and {_shown(p)} "
                "(photos and masks pair by stem)",
            )
        found[p.stem] = p
    return found


def list_masks(masks_dir: Path, images: dict[str, Path]) -> dict[str, Path]:
    """Masks of ``masks_dir`` by the stem of their photo in ``images`` (stem ->
    path, :func:`list_images`); a mask without a photo, or two masks of one
    photo, are an error."""
    by_name = {p.name: s for s, p in images.items()}
    masks: dict[str, Path] = {}
    for p in sorted(masks_dir.iterdir()):
        if not p.is_file() or p.name.startswith(".") or p.suffix.lower() not in _MASK_EXTENSIONS:
            continue
        stem = p.stem if p.stem in images else by_name.get(p.stem)
        if stem is None:
            raise view_error(p.stem, f"mask {_shown(p)} has no photo {p.stem}.(png|jpg|jpeg)")
        if stem in masks:
            raise view_error(stem, f"two masks: {_shown(masks[stem])} and {_shown(p)}")
        masks[stem] = p
    return masks


def require_masks(masks_dir: Path, masks: dict[str, Path], images: dict[str, Path], stems) -> None:
    """Raise for the first of ``stems`` (sorted) that has no mask in ``masks``
    (:func:`list_masks` of ``masks_dir``)."""
    for stem in sorted(stems):
        if stem not in masks:
            raise view_error(
                stem, f"no mask {masks_dir.name}/{stem}.png for {_shown(images[stem])}"
            )


def _decode(path: Path, stem: str, folder: str, flags: int) -> np.ndarray:
    """``cv2.imdecode`` of ``folder/path.name``, or a one-line error naming the view."""
    try:
        buf = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise view_error(stem, f"cannot read {folder}/{path.name} ({e.strerror})") from None
    img = cv2.imdecode(buf, flags | cv2.IMREAD_IGNORE_ORIENTATION) if buf.size else None
    if img is None:
        raise view_error(stem, f"{folder}/{path.name} is not a readable image")
    return img


def read_image(path: Path, stem: str) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB photo."""
    img = _decode(path, stem, "images", cv2.IMREAD_COLOR)
    return np.ascontiguousarray(img[..., ::-1])


def read_mask(path: Path, stem: str) -> np.ndarray:
    """``(H, W)`` bool hair mask (True = hair; conventions in the module docstring)."""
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
