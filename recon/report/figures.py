"""The report's per-view pictures: strands drawn over a photo, the orientation
error map and the mask comparison. Images are RGB uint8 ``(H, W, 3)``.
"""

from __future__ import annotations

import numbers

import cv2
import numpy as np

from recon.strand_view import ProjectedStrands

__all__ = [
    "MASK_ONLY_RGB",
    "STRANDS_AND_MASK_RGB",
    "STRANDS_ONLY_RGB",
    "UNMEASURED_RGB",
    "colormap",
    "draw_strands",
    "error_image",
    "mask_image",
]

# mask comparison colours, RGB
STRANDS_AND_MASK_RGB = (70, 200, 90)
STRANDS_ONLY_RGB = (235, 70, 60)
MASK_ONLY_RGB = (60, 130, 245)
UNMEASURED_RGB = (150, 150, 150)
"""Error map: in the mask, not compared."""


def colormap(values: np.ndarray, cmap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """``(...,)`` values in [0, 1] -> ``(..., 3)`` RGB uint8 through an OpenCV colour map."""
    v = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64)), 0.0, 1.0)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cmap)[:, 0, ::-1]
    return lut[np.round(v * 255).astype(np.int64)]


def _index_colours(n: int) -> np.ndarray:
    """``(n, 3)`` RGB: well-spread hues by strand index (golden-ratio steps)."""
    if n == 0:
        return np.zeros((0, 3))
    hue = np.round((np.arange(n) * 0.6180339887 % 1.0) * 179).astype(np.uint8)
    hsv = np.stack([hue, np.full(n, 190, np.uint8), np.full(n, 255, np.uint8)], axis=1)
    return cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0].astype(np.float64)


def _strand_colours(color, proj: ProjectedStrands, depth: np.ndarray) -> np.ndarray:
    n = len(proj)
    if color is None:
        return _index_colours(n)
    if isinstance(color, str):
        if color != "depth":
            raise ValueError(f"color must be None, 'depth', an RGB triple or (N, 3), got {color!r}")
        finite = np.isfinite(depth)
        if not finite.any():
            return np.zeros((n, 3))
        lo, hi = depth[finite].min(), depth[finite].max()
        near = 1.0 - (depth - lo) / max(hi - lo, 1e-12)  # 1 = nearest
        return colormap(near).astype(np.float64)
    c = np.asarray(color, dtype=np.float64)
    if c.shape == (3,):
        return np.broadcast_to(c, (n, 3))
    if c.shape == (n, 3):
        return c
    raise ValueError(f"color must be an RGB triple or ({n}, 3), got shape {c.shape}")


def draw_strands(
    image: np.ndarray,
    proj: ProjectedStrands,
    color=None,
    thickness: int = 1,
    max_strands: int = 4000,
    seed: int = 0,
) -> np.ndarray:
    """Draw the visible parts of projected strands over an image.

    Strands with a visible segment are drawn far to near (painter's order by
    the mean depth of their visible points) as antialiased polylines of their
    runs of visible segments; at most ``max_strands`` of them, a seeded random
    subset.

    Args:
        image: ``(H, W, 3)`` uint8 RGB; not modified.
        proj: the strands in this image's camera.
        color: None (a hue per strand index), ``"depth"`` (a colour map, near
            = warm), one RGB triple, or ``(N, 3)`` RGB per strand (0..255).
        thickness: line width in pixels.
        max_strands: most strands drawn.
        seed: picks the subset.

    Returns:
        ``(H, W, 3)`` uint8 RGB, a new array.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8, got {img.dtype} {img.shape}")
    if not isinstance(thickness, numbers.Integral) or thickness < 1:
        raise ValueError(f"thickness must be an integer >= 1, got {thickness!r}")
    out = np.ascontiguousarray(img).copy()
    depth = proj.mean_depth()
    colours = _strand_colours(color, proj, depth)
    seg = proj.visible_segments()
    drawn = np.flatnonzero(seg.any(1))
    if len(drawn) > max_strands:
        rng = np.random.default_rng(seed)
        drawn = np.sort(rng.choice(drawn, size=max(int(max_strands), 0), replace=False))
    drawn = drawn[np.argsort(-depth[drawn], kind="stable")]  # far first
    fixed = np.round(proj.uv * 16).astype(np.int32)  # 4 fractional bits (shift=4)
    for i in drawn:
        row = seg[i]
        if row.all():
            runs = [fixed[i]]
        else:
            edges = np.diff(np.concatenate([[0], row.astype(np.int8), [0]]))
            starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
            runs = [fixed[i, a : b + 1] for a, b in zip(starts, stops, strict=True)]
        c = colours[i]
        cv2.polylines(
            out, runs, False, (float(c[0]), float(c[1]), float(c[2])), int(thickness),
            cv2.LINE_AA, 4,
        )  # fmt: skip
    return out


def error_image(photo: np.ndarray, mask: np.ndarray, err: np.ndarray) -> np.ndarray:
    """Angle error ``err (H, W)`` 0..90 deg (turbo) over the dimmed ``photo``;
    grey where in the hair ``mask`` but not compared (``err`` NaN)."""
    out = photo.astype(np.float64) * 0.35
    measured = np.isfinite(err)
    grey = mask & ~measured
    out[grey] = 0.4 * out[grey] + 0.6 * np.asarray(UNMEASURED_RGB, dtype=np.float64)
    out[measured] = colormap(err[measured] / 90.0)
    return np.clip(out, 0, 255).astype(np.uint8)


def mask_image(photo: np.ndarray, mask: np.ndarray, foot: np.ndarray) -> np.ndarray:
    """Agreement of the hair ``mask`` and the strands' footprint ``foot`` (both
    ``(H, W)`` bool) over the dimmed ``photo``."""
    out = photo.astype(np.float64) * 0.35
    for sel, colour in (
        (mask & foot, STRANDS_AND_MASK_RGB),
        (foot & ~mask, STRANDS_ONLY_RGB),
        (mask & ~foot, MASK_ONLY_RGB),
    ):
        out[sel] = 0.25 * out[sel] + 0.75 * np.asarray(colour, dtype=np.float64)
    return np.clip(out, 0, 255).astype(np.uint8)
