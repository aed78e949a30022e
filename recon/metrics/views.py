"""Per-view 2D metrics: how well the strands explain each calibrated view.

A reconstructed groom is judged the way the fit sees it: projected into every
view (:mod:`recon.strand_view`) and compared with that view's measured 2D
orientation map and hair mask.

Definitions used by :func:`view_metrics`:

* the *footprint* of the strands is the covered pixels of
  :func:`recon.strand_view.strand_orientation_image` dilated by a disk of
  radius :func:`footprint_radius` (2 px at 512 px image width, proportional to
  the width), since a rendered strand is about one pixel wide while a photo's
  hair mask is filled;
* orientation error is compared on pixels that are in the mask, covered by a
  strand and measured with ``conf >= confident``.

Speed (2-core CPU): the z-buffer dominates and grows with the total projected
length of the strands, about 0.5 s for 10K long strands at 384² and several
seconds for 150K at 512² per view, which is why :func:`view_metrics` takes
``max_strands``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from recon.orientation import CONFIDENT, angular_error_deg
from recon.strand_view import (
    as_strand_array,
    project_strands,
    strand_orientation_image,
    strand_subset,
)

if TYPE_CHECKING:
    from recon.capture import View

__all__ = [
    "ViewComparison",
    "checked_orientations",
    "compare_view",
    "footprint",
    "footprint_radius",
    "view_metrics",
]


def footprint_radius(width: int) -> int:
    """Dilation radius (pixels) of the strands' footprint: 2 px per 512 px of width."""
    return max(1, round(2 * width / 512))


def footprint(coverage: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: ``coverage`` dilated by a disk of :func:`footprint_radius`.

    ``cv2.dilate``, not ``kornia.morphology.dilation``: kornia gives the same
    pixels but unfolds a ``(2r+1)²`` window per pixel (at 2048² and r = 8: 35 s
    and 5 GB against cv2's 34 ms), and the metrics run at photo resolution.
    """
    cov = np.asarray(coverage, dtype=bool)
    r = footprint_radius(cov.shape[1])
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(cov.astype(np.uint8), disk) > 0


def _ratio(num: int, den: int) -> float | None:
    return float(num / den) if den > 0 else None


@dataclass
class ViewComparison:
    """The strands against one view's measurements.

    Attributes:
        row: the numbers of :func:`view_metrics` (without ``view``).
        error: ``(H, W)`` angle error in degrees, NaN where not compared.
        footprint: ``(H, W)`` bool footprint of the strands.
    """

    row: dict
    error: np.ndarray
    footprint: np.ndarray


def compare_view(theta_s, coverage, theta_m, conf, mask, confident: float) -> ViewComparison:
    """Compare the strands' orientation image ``theta_s``, ``coverage`` with the
    measured ``theta_m``, ``conf`` and hair ``mask`` (all ``(H, W)``)."""
    foot = footprint(coverage)
    measured = mask & coverage & (conf >= confident) & np.isfinite(theta_m)
    err = np.full(mask.shape, np.nan)
    err[measured] = angular_error_deg(theta_s[measured], theta_m[measured])
    inter = int((foot & mask).sum())
    union = int((foot | mask).sum())
    row = {
        "orientation_error_deg": float(np.median(err[measured])) if measured.any() else None,
        "orientation_pixels": int(measured.sum()),
        "mask_iou": _ratio(inter, union),
        "coverage": _ratio(inter, int(mask.sum())),
        "precision": _ratio(inter, int(foot.sum())),
    }
    return ViewComparison(row, err, foot)


def _numpy(a) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().numpy()
    return np.asarray(a)


def checked_orientations(
    views: Sequence[View], orientations: Sequence[tuple[np.ndarray, np.ndarray]]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Check that every view has an ``(H, W)`` theta, conf, mask and ``(H, W, 3)``
    image of its camera's size (ValueError naming the view if not); returns the
    ``(theta, conf)`` pairs as numpy arrays."""
    if len(views) != len(orientations):
        raise ValueError(f"{len(views)} views but {len(orientations)} orientation maps")
    out = []
    for view, item in zip(views, orientations, strict=True):
        h, w = view.camera.height, view.camera.width
        if len(item) != 2:
            raise ValueError(f"view {view.stem!r}: orientations must be (theta, conf) pairs")
        for name, a in zip(("theta", "conf"), item, strict=True):
            if np.shape(a) != (h, w):
                raise ValueError(
                    f"view {view.stem!r}: {name} is {np.shape(a)}, the camera is {(h, w)}"
                )
        if np.shape(view.mask) != (h, w):
            raise ValueError(f"view {view.stem!r}: mask is {np.shape(view.mask)}, not {(h, w)}")
        if np.shape(view.image) != (h, w, 3):
            raise ValueError(
                f"view {view.stem!r}: image is {np.shape(view.image)}, not {(h, w, 3)}"
            )
        out.append((_numpy(item[0]), _numpy(item[1])))
    return out


def view_metrics(
    strands: np.ndarray,
    views: Sequence[View],
    orientations: Sequence[tuple[np.ndarray, np.ndarray]],
    head_mesh=None,
    confident: float = CONFIDENT,
    *,
    max_strands: int | None = None,
    seed: int = 0,
) -> list[dict]:
    """How well the strands explain every view.

    Args:
        strands: ``(N, L, 3)`` world points, metres.
        views: the calibrated views (:class:`recon.capture.View`: camera,
            image, hair mask, stem).
        orientations: per view ``(theta (H, W), conf (H, W))`` as made by
            :func:`recon.orientation.orientation_maps` / ``load_orientation``
            (theta radians, NaN outside the mask).
        head_mesh: optional head mesh in the same frame (hides strands behind it).
        confident: confidence threshold of the compared pixels.
        max_strands: evaluate a seeded random subset of at most this many
            strands (None: all; 150K strands cost several seconds per 512² view).
        seed: picks the subset.

    Returns:
        One dict per view: ``view`` (stem), ``orientation_error_deg`` (median
        undirected angle, degrees, between the strands' and the measured
        orientation over pixels in the mask, covered by a strand and with
        ``conf >= confident``; None when there are none), ``orientation_pixels``
        (their number), ``mask_iou``, ``coverage`` (fraction of the mask in the
        footprint) and ``precision`` (fraction of the footprint in the mask);
        the ratios are None when undefined (empty mask or footprint). None is
        JSON's null.
    """
    pts = as_strand_array(strands)
    maps = checked_orientations(views, orientations)
    pts = pts[strand_subset(len(pts), max_strands, seed)]
    out = []
    for view, (theta_m, conf) in zip(views, maps, strict=True):
        cam = view.camera
        proj = project_strands(pts, cam, head_mesh)
        theta_s, coverage = strand_orientation_image(proj, cam.height, cam.width)
        cmp = compare_view(
            theta_s,
            coverage,
            theta_m.astype(np.float64),
            np.nan_to_num(conf.astype(np.float64)),
            np.asarray(view.mask, dtype=bool),
            confident,
        )
        out.append({"view": view.stem} | cmp.row)
    return out
