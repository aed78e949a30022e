"""Statistics of a groom: strand lengths, curl radius, messiness (paper Eq. 8).

All inputs are strands ``(N, L, 3)`` in metres; results are in metres unless
a name says otherwise.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def strand_lengths(points: np.ndarray) -> np.ndarray:
    """``(N,)`` arc length of each strand."""
    p = np.asarray(points, dtype=np.float64)
    return np.linalg.norm(np.diff(p, axis=1), axis=-1).sum(axis=1)


def _moving_average(p: np.ndarray, window: np.ndarray) -> np.ndarray:
    """Per-strand centred moving average of ``p (N, L, 3)`` with odd ``window (N,)``."""
    n, length, _ = p.shape
    c = np.concatenate([np.zeros((n, 1, 3)), np.cumsum(p, axis=1)], axis=1)
    idx = np.arange(length)[None, :]
    half = (window[:, None] - 1) // 2
    lo = np.clip(idx - half, 0, length - 1)
    hi = np.clip(idx + half, 0, length - 1)
    rows = np.arange(n)[:, None]
    return (c[rows, hi + 1] - c[rows, lo]) / (hi - lo + 1)[..., None]


def curl_radii(points: np.ndarray) -> np.ndarray:
    """``(N,)`` estimated curl (helix) radius of each strand.

    The dominant period of the strand's wiggle is found from the spectrum of
    its high-passed positions; the centre-line is the moving average over one
    period, and the radius is the median distance of the strand from it. A
    straight strand gives about 0; a helix gives its radius.
    """
    p = np.asarray(points, dtype=np.float64)
    n, length, _ = p.shape
    trend = _moving_average(p, np.full(n, max(length // 4 | 1, 3)))
    wiggle = p - trend
    spec = np.abs(np.fft.rfft(wiggle, axis=1)).sum(axis=-1)  # (N, bands)
    spec[:, :3] = 0.0  # ignore the slow drape (< 3 cycles per strand)
    cycles = np.maximum(np.argmax(spec, axis=1), 3)
    window = np.maximum(np.round(length / cycles).astype(int) | 1, 3)
    centre = _moving_average(p, window)
    dist = np.linalg.norm(p - centre, axis=-1)
    margin = length // 10  # the ends of a moving average are biased
    return np.median(dist[:, margin : length - margin], axis=1)


def messiness(points: np.ndarray, neighbours: int = 4) -> float:
    """Paper Eq. 8: mean over strands of the mean displacement difference
    ``||d_ik - d_jk||`` to the ``neighbours`` strands with the nearest roots."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return 0.0
    k = min(neighbours, len(p) - 1)
    _, idx = cKDTree(p[:, 0]).query(p[:, 0], k=k + 1)
    d = np.diff(p, axis=1)  # (N, L-1, 3)
    nb = idx[:, 1:]  # drop self
    diff = np.linalg.norm(d[:, None] - d[nb], axis=-1)  # (N, k, L-1)
    return float(diff.mean())


def groom_summary(points: np.ndarray) -> dict[str, float]:
    """Length median/max (cm), median curl radius (mm) and messiness (mm)."""
    lengths = strand_lengths(points)
    return {
        "length_median_cm": float(np.median(lengths) * 100),
        "length_max_cm": float(lengths.max() * 100),
        "curl_radius_mm": float(np.median(curl_radii(points)) * 1000),
        "messiness_mm": messiness(points) * 1000,
    }
