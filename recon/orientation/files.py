"""Orientation maps on disk (``<stem>_orient.npy``, ``<stem>_conf.npy``) and their
colour-coded previews."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import torch

from prior import GroomfitError
from prior.formats.common import FormatError, atomic_output
from recon.orientation.config import wrap_angle

__all__ = ["load_orientation", "orientation_preview", "save_orientation"]


def orientation_preview(theta, conf, vmax: float | None = None) -> np.ndarray:
    """Colour-coded preview of one view, ``(H, W, 3)`` uint8 **BGR** (for cv2.imwrite).

    Hue = 2 theta (so 0 and pi meet: horizontal red, 45 degrees down-right
    green-yellow, vertical cyan, ...), full saturation, value = conf / vmax
    clipped to [0, 1]; black where theta is NaN (outside the mask).

    Args:
        theta, conf: ``(H, W)`` numpy or torch (radians, confidence).
        vmax: confidence shown at full brightness; None uses the 99th
            percentile of the confidence inside the mask.
    """
    theta = _numpy2d(theta, "theta")
    conf = _numpy2d(conf, "conf")
    if theta.shape != conf.shape:
        raise GroomfitError(f"theta {theta.shape} and conf {conf.shape} differ in size")
    inside = np.isfinite(theta)
    if vmax is None:
        vmax = float(np.percentile(conf[inside], 99)) if inside.any() else 1.0
    vmax = max(vmax, 1e-12)
    hue = np.where(inside, np.degrees(np.remainder(np.nan_to_num(theta), np.pi)), 0.0)
    hsv = np.empty((*theta.shape, 3), dtype=np.uint8)
    hsv[..., 0] = np.round(hue).astype(np.int64) % 180  # OpenCV 8-bit hue: degrees / 2
    hsv[..., 1] = 255
    value = np.clip(np.nan_to_num(conf) / vmax, 0.0, 1.0) * inside
    hsv[..., 2] = np.round(value * 255).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def _numpy2d(a, name: str) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().numpy()
    a = np.asarray(a)
    if a.ndim != 2 or a.dtype.kind != "f":
        raise GroomfitError(f"{name} must be a float (H, W) array, got {a.dtype} {a.shape}")
    return a


def _paths(directory, stem: str) -> tuple[Path, Path, Path]:
    d = Path(directory)
    return d / f"{stem}_orient.npy", d / f"{stem}_conf.npy", d / f"{stem}_orient.png"


def save_orientation(directory, stem: str, theta, conf, preview: bool = True) -> list[Path]:
    """Write one view's maps: ``<stem>_orient.npy``, ``<stem>_conf.npy``, ``<stem>_orient.png``.

    Args:
        directory: an existing folder.
        stem: the view's file stem (pairs with the image and mask).
        theta: ``(H, W)`` radians in [0, pi), NaN outside the mask.
        conf: ``(H, W)`` confidence, 0 outside the mask.
        preview: also write the PNG of :func:`orientation_preview`.

    Writes atomically (temporary file + rename); returns the paths written.
    """
    theta = _numpy2d(theta, "theta")
    if np.isinf(theta).any() or not np.isfinite(_numpy2d(conf, "conf")).all():
        raise GroomfitError("theta has infinite values or conf has NaN/infinite values")
    theta = np.where(np.isfinite(theta), wrap_angle(theta.astype(np.float32)), np.float32(np.nan))
    conf = _numpy2d(conf, "conf").astype(np.float32)
    if theta.shape != conf.shape:
        raise GroomfitError(f"theta {theta.shape} and conf {conf.shape} differ in size")
    if not Path(directory).is_dir():
        raise GroomfitError(f"{os.fspath(directory)}: folder does not exist")
    p_orient, p_conf, p_png = _paths(directory, stem)
    for path, arr in ((p_orient, theta), (p_conf, conf)):
        with atomic_output(path) as tmp:
            np.save(tmp, arr)
    written = [p_orient, p_conf]
    if preview:
        with atomic_output(p_png) as tmp:
            if not cv2.imwrite(str(tmp), orientation_preview(theta, conf)):
                raise FormatError(p_png, "cannot write PNG")
        written.append(p_png)
    return written


def load_orientation(directory, stem: str) -> tuple[np.ndarray, np.ndarray]:
    """Read what :func:`save_orientation` wrote: ``(theta, conf)`` ``(H, W)`` float32.

    Checks that both files exist, are 2D float arrays of one size, theta is in
    [0, pi) or NaN and conf is finite; raises :class:`FormatError` (a
    GroomfitError naming the file) otherwise.
    """
    p_orient, p_conf, _ = _paths(directory, stem)
    out = []
    for path in (p_orient, p_conf):
        if not path.is_file():
            raise FormatError(path, "no such file")
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            reason = (str(e).splitlines() or [type(e).__name__])[0]
            raise FormatError(path, f"not a readable .npy file ({reason})") from None
        if arr.ndim != 2 or arr.dtype.kind != "f":
            raise FormatError(path, f"expected a float (H, W) array, got {arr.dtype} {arr.shape}")
        out.append(arr.astype(np.float32, copy=False))
    theta, conf = out
    if theta.shape != conf.shape:
        raise FormatError(p_conf, f"size {conf.shape} differs from {p_orient.name} {theta.shape}")
    finite = np.isfinite(theta)
    if np.isinf(theta).any() or (finite & ((theta < 0) | (theta >= np.pi))).any():
        raise FormatError(p_orient, "orientations outside [0, pi)")
    if not np.isfinite(conf).all():
        raise FormatError(p_conf, "confidence contains NaN or infinite values")
    return theta, conf
