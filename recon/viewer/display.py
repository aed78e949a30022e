"""Strands as the browser draws them: a seeded subset, fewer points per
strand, one colour per point, as line segments.

A 150K-strand groom of 100 points is 15M segments, far more than a browser
draws at interactive rates; :func:`display_strands` keeps ``max_strands``
strands (a seeded random subset, the files are never changed) of
``points`` points each, which is what the viewer and the report's 3D page
send. Colour modes (:data:`COLOR_MODES`):

* ``direction``: the absolute unit tangent as RGB (x red, y green, z blue in
  the capture frame; undirected, so a strand and its reverse match);
* ``depth``: distance from the head surface (0 -> 3 cm and beyond), the
  template head's SDF when the head is placed, else the distance from the
  roots' centroid normalised over the groom;
* ``random``: one colour per strand;
* ``error``: distance to the nearest ground-truth point, 0 (green) -> 10 mm
  and beyond (red).
"""

from __future__ import annotations

import colorsys

import numpy as np

from prior import GroomfitError

__all__ = ["COLOR_MODES", "ERROR_SCALE_M", "display_strands", "point_colors", "to_segments"]

COLOR_MODES = ("direction", "depth", "random", "error")
ERROR_SCALE_M = 0.010
"""Distance to the truth (metres) drawn fully red in the ``error`` mode."""
DEPTH_SCALE_M = 0.03
"""Distance from the head (metres) at the far end of the ``depth`` colour map."""


def display_strands(strands: np.ndarray, max_strands: int, points: int = 32,
                    seed: int = 0) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """A seeded subset of ``strands (N, L, 3)`` resampled to ``points`` each.

    Returns ``(subset (K, points, 3) float32, index (K,))``, ``K = min(N,
    max_strands)``; resampling is by index along the stored points (the
    strands keep their shape at the scale of a point's spacing).
    """
    from recon.strand_view import strand_subset

    s = np.asarray(strands)
    if s.ndim != 3 or s.shape[-1] != 3 or s.shape[1] < 2:
        raise ValueError(f"strands must be (N, L >= 2, 3), got {s.shape}")
    if max_strands < 1 or points < 2:
        raise GroomfitError("max-strands must be >= 1 and points per strand >= 2")
    index = strand_subset(len(s), max_strands, seed)
    keep = np.unique(np.round(np.linspace(0, s.shape[1] - 1, min(points, s.shape[1]))).astype(int))
    return np.ascontiguousarray(s[index][:, keep], np.float32), index


def _ramp(t: np.ndarray, low, high) -> np.ndarray:
    """``(..., 3)`` uint8: ``t`` in [0, 1] from colour ``low`` to ``high``."""
    t = np.clip(np.asarray(t, np.float32), 0.0, 1.0)[..., None]
    return ((1 - t) * np.asarray(low, np.float32) + t * np.asarray(high, np.float32)).astype(
        np.uint8
    )


def point_colors(strands: np.ndarray, mode: str, *, head_distance=None,
                 truth: np.ndarray | None = None, seed: int = 0) -> np.ndarray:  # fmt: skip
    """``(N, L, 3)`` uint8 RGB per point of ``strands (N, L, 3)`` (module docstring).

    Args:
        mode: one of :data:`COLOR_MODES`.
        head_distance: ``callable((P, 3)) -> (P,)`` distance from the head
            surface, or None (``depth`` then uses the roots' centroid).
        truth: ``(M, K, 3)`` ground-truth strands (``error`` needs them).
        seed: the ``random`` colours.
    """
    s = np.asarray(strands, np.float64)
    if s.ndim != 3 or s.shape[-1] != 3 or s.shape[1] < 2:
        raise ValueError(f"strands must be (N, L >= 2, 3), got {s.shape}")
    n, length, _ = s.shape
    if mode == "direction":
        tan = np.gradient(s, axis=1)
        tan /= np.linalg.norm(tan, axis=-1, keepdims=True).clip(min=1e-12)
        return (np.abs(tan) * 255).astype(np.uint8)
    if mode == "depth":
        flat = s.reshape(-1, 3)
        d = head_distance(flat) if head_distance is not None else None
        if d is None:  # no head: how far out from the roots' centre, over the groom
            d = np.linalg.norm(flat - s[:, 0].mean(0), axis=1)
            d = (d - d.min()) / max(np.ptp(d), 1e-12) * DEPTH_SCALE_M
        t = np.asarray(d, np.float64).reshape(n, length) / DEPTH_SCALE_M
        return _ramp(t, (40, 60, 200), (250, 220, 60))
    if mode == "random":
        hues = np.random.default_rng(seed).random(n)
        rgb = np.array([colorsys.hsv_to_rgb(h, 0.75, 0.95) for h in hues]) * 255
        return np.repeat(rgb.astype(np.uint8)[:, None], length, axis=1)
    if mode == "error":
        if truth is None:
            raise GroomfitError("colour by error needs a ground truth (the capture's gt/)")
        from scipy.spatial import cKDTree

        d, _ = cKDTree(np.asarray(truth, np.float64).reshape(-1, 3)).query(s.reshape(-1, 3),
                                                                           workers=-1)  # fmt: skip
        return _ramp(d.reshape(n, length) / ERROR_SCALE_M, (40, 200, 60), (230, 40, 40))
    raise GroomfitError(f"colour mode must be one of {', '.join(COLOR_MODES)}, not {mode!r}")


def to_segments(strands: np.ndarray, colors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``strands (N, L, 3)`` and ``colors (N, L, 3)`` as ``(N (L-1), 2, 3)``
    float32 segment end points and uint8 end colours."""
    s, c = np.asarray(strands, np.float32), np.asarray(colors, np.uint8)
    if s.shape != c.shape or s.ndim != 3 or s.shape[1] < 2:
        raise ValueError(
            f"strands and colors must both be (N, L >= 2, 3), got {s.shape}, {c.shape}"
        )
    seg = np.stack([s[:, :-1], s[:, 1:]], axis=2).reshape(-1, 2, 3)
    col = np.stack([c[:, :-1], c[:, 1:]], axis=2).reshape(-1, 2, 3)
    return seg, col
