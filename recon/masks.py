"""Approximate automatic hair masks, for captures that come without ``masks/``.

This is a classical fallback, not a hair segmenter. It assumes one subject in
front of a background that is mostly visible along the image border, and that
hair is more finely textured than skin, clothing and background. Expect ragged
borders, the face or neck counted as hair in views where little hair shows,
smooth (e.g. wet or slicked) hair missed, and beards counted as hair. On
groomfit's rendered benchmark views (``recon.render``) it reaches an IoU of
about 0.75 against the true masks (0.36 to 0.99 per view). The loader warns
whenever it is used (``Capture.auto_masks`` is True); real masks from any
matting or segmentation tool give a much better fit.

Method, on a copy shrunk to ``work_size`` pixels:

1. Background colours: k-means (k = 3) of the CIELAB colours of a border ring
   (3 % of the longer side); clusters holding at least 15 % of the ring are
   background, each with its RMS radius.
2. Foreground: GrabCut initialised from that model (ring pixels of a
   background colour are fixed background, other pixels within 2.5 radii of a
   background colour probable background, the rest probable foreground), which
   copes with a subject that touches the image border; the largest connected
   component, holes filled.
3. Texture density: the absolute Laplacian of the grey image (computed at up to
   twice the working resolution, so strands are still resolved, then
   area-averaged), averaged over the foreground in a window of 1/16 of the
   longer side, and ranked within the foreground.
4. Hair: a second GrabCut inside the foreground: the densest 15 % is fixed
   hair, the upper half of the ranking probable hair, the rest probable
   background; GrabCut's colour models settle the rest. Components smaller
   than a tenth of the largest are dropped, the mask is closed (3 x 3) and
   scaled back to the input size.
"""

from __future__ import annotations

import cv2
import kornia
import numpy as np
import torch

__all__ = ["auto_hair_mask", "close_mask"]


def close_mask(mask: np.ndarray, size: int = 3) -> np.ndarray:
    """Morphological closing of ``mask (H, W)`` (bool or 0/1) with a ``size x size``
    square; pixels outside the image count for neither step. Returns ``(H, W)`` bool."""
    t = torch.from_numpy(np.asarray(mask, dtype=np.float32))[None, None]
    return kornia.morphology.closing(t, torch.ones(size, size))[0, 0].numpy() > 0.5


def _largest_component(mask: np.ndarray) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, dtype=bool)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """Fill background regions that do not touch the image border."""
    n, labels = cv2.connectedComponents((~mask).astype(np.uint8), connectivity=4)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    holes = np.isin(labels, np.setdiff1d(np.arange(1, n), border))
    return mask | holes


def _grabcut(bgr: np.ndarray, init: np.ndarray, iterations: int) -> np.ndarray:
    """GrabCut from a label image; returns foreground (definite or probable)."""
    gc = init.copy()
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    present = set(np.unique(gc).tolist())
    if not (present & {cv2.GC_BGD, cv2.GC_PR_BGD} and present & {cv2.GC_FGD, cv2.GC_PR_FGD}):
        return np.isin(gc, (cv2.GC_FGD, cv2.GC_PR_FGD))  # one class only: nothing to cut
    try:
        cv2.grabCut(bgr, gc, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error:  # too few samples for a colour model: keep the initial labels
        pass
    return np.isin(gc, (cv2.GC_FGD, cv2.GC_PR_FGD))


def _foreground(bgr: np.ndarray, iterations: int) -> np.ndarray:
    h, w = bgr.shape[:2]
    lab = cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB).astype(np.float32)
    b = max(2, round(0.03 * max(h, w)))
    ring = np.zeros((h, w), bool)
    ring[:b] = ring[-b:] = True
    ring[:, :b] = ring[:, -b:] = True
    pix = np.ascontiguousarray(lab[ring].reshape(-1, 3))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
    _, labels, centres = cv2.kmeans(pix, 3, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    labels = labels.ravel()
    dist = np.full((h, w), np.inf, np.float32)
    for k in range(3):
        members = pix[labels == k]
        if len(members) < 0.15 * len(pix):
            continue
        radius = max(4.0, float(np.sqrt(((members - centres[k]) ** 2).sum(axis=1).mean())))
        dist = np.minimum(dist, np.linalg.norm(lab - centres[k], axis=2) / radius)
    background = dist < 2.5
    init = np.full((h, w), cv2.GC_PR_FGD, np.uint8)
    init[background] = cv2.GC_PR_BGD
    init[background & ring] = cv2.GC_BGD
    return _fill_holes(_largest_component(_grabcut(bgr, init, iterations)))


def _texture_rank(image: np.ndarray, fg: np.ndarray, scale: float, window: float) -> np.ndarray:
    """Rank in [0, 1) of the local texture density of each foreground pixel."""
    H, W = image.shape[:2]
    h, w = fg.shape
    s2 = min(1.0, 2 * scale)
    fine = image
    if s2 < 1:
        size = (max(8, round(W * s2)), max(8, round(H * s2)))
        fine = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    grey = cv2.cvtColor(fine, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    lap = np.abs(cv2.Laplacian(grey, cv2.CV_32F, ksize=3))
    lap = cv2.resize(lap, (w, h), interpolation=cv2.INTER_AREA) if lap.shape != (h, w) else lap
    k = max(3, round(window * max(h, w)) | 1)
    fgf = fg.astype(np.float32)
    density = cv2.blur(lap * fgf, (k, k)) / np.maximum(cv2.blur(fgf, (k, k)), 1e-6)
    values = np.sort(density[fg])
    return np.searchsorted(values, density) / max(len(values), 1)


def auto_hair_mask(
    image: np.ndarray,
    *,
    work_size: int = 256,
    window: float = 1 / 16,
    iterations: int = 4,
    seed: int = 0,
) -> np.ndarray:
    """An approximate hair mask of one photo (method and limits in the module docstring).

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        work_size: longer side of the working copy, in pixels.
        window: texture-density window, as a fraction of the longer side.
        iterations: GrabCut iterations per pass.
        seed: OpenCV RNG seed (k-means and GrabCut's GMM initialisation).

    Returns:
        ``(H, W)`` bool, True = hair. May be empty.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    H, W = image.shape[:2]
    scale = min(1.0, work_size / max(H, W))
    w, h = max(8, round(W * scale)), max(8, round(H * scale))
    small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA) if (w, h) != (W, H) else image
    bgr = np.ascontiguousarray(small[..., ::-1])
    cv2.setRNGSeed(seed)

    fg = _foreground(bgr, iterations)
    if fg.sum() < 16:
        return np.zeros((H, W), bool)
    rank = _texture_rank(image, fg, scale, window)
    init = np.full((h, w), cv2.GC_BGD, np.uint8)
    init[fg] = cv2.GC_PR_BGD
    init[fg & (rank > 0.5)] = cv2.GC_PR_FGD
    init[fg & (rank > 0.85)] = cv2.GC_FGD
    hair = _grabcut(bgr, init, iterations) & fg

    n, labels, stats, _ = cv2.connectedComponentsWithStats(hair.astype(np.uint8), connectivity=8)
    if n > 1:
        areas = stats[1:, cv2.CC_STAT_AREA]
        hair = np.isin(labels, 1 + np.flatnonzero(areas >= 0.1 * areas.max()))
    hair = close_mask(hair)
    if (w, h) != (W, H):
        hair = cv2.resize(hair.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR) > 0.5
    return hair.astype(bool)
