"""The OpenCV reference the torch path is tested against: ``cv2.getGaborKernel`` +
``cv2.filter2D`` and numpy post-processing, the same definitions written apart."""

from __future__ import annotations

import cv2
import numpy as np

from recon.orientation.config import OrientationConfig, bank_angles, wrap_angle
from recon.orientation.gabor import (
    distance_weights,
    kernel_grid,
    normalise_kernels,
    parabola_offset,
)
from recon.orientation.maps import blur_size

__all__ = ["reference_orientation", "reference_responses"]


def reference_responses(gray: np.ndarray, config: OrientationConfig | None = None) -> np.ndarray:
    """OpenCV reference of :func:`filter_responses` for one view.

    ``cv2.getGaborKernel`` with ``theta = strand angle + pi/2`` (OpenCV's theta
    is the stripe normal), ``psi = 0`` / ``pi/2``, the same zero-DC and gain
    normalisation, ``cv2.filter2D`` (correlation, ``BORDER_REFLECT_101``), in
    float64.

    Args:
        gray: ``(H, W)`` float image in [0, 1].

    Returns:
        ``(n_orient, H, W)`` float64 responses.
    """
    config = config or OrientationConfig()
    gray = np.asarray(gray, dtype=np.float64)
    k = config.kernel_size
    _, u = kernel_grid(config)
    out = np.empty((config.n_orient, *gray.shape))
    for i, angle in enumerate(bank_angles(config.n_orient)):
        args = ((k, k), config.sigma, angle + np.pi / 2, config.wavelength, config.gamma)
        even = cv2.getGaborKernel(*args, 0.0, cv2.CV_64F)
        odd = cv2.getGaborKernel(*args, np.pi / 2, cv2.CV_64F)
        even, odd = normalise_kernels(even, odd, u[i], config.wavelength)
        e = cv2.filter2D(gray, cv2.CV_64F, even, borderType=cv2.BORDER_REFLECT_101)
        if config.response == "even":
            out[i] = np.abs(e)
        else:
            o = cv2.filter2D(gray, cv2.CV_64F, odd, borderType=cv2.BORDER_REFLECT_101)
            out[i] = np.hypot(e, o)
    return out


def reference_orientation(gray: np.ndarray, mask=None, config: OrientationConfig | None = None):
    """OpenCV/numpy reference of :func:`orientation_maps` for one ``(H, W)`` view.

    Returns:
        ``(theta, conf)`` ``(H, W)`` float64, masked like :func:`orientation_maps`.
    """
    config = config or OrientationConfig()
    gray = np.asarray(gray, dtype=np.float64)
    n = config.n_orient
    w = distance_weights(n)
    src = gray
    for it in range(config.iterations + 1):
        resp = reference_responses(src, config)
        k = resp.argmax(axis=0)
        peak = np.take_along_axis(resp, k[None], axis=0)[0]
        # rolled[j] = resp[(k + j) % n]
        idx = (k[None] + np.arange(n)[:, None, None]) % n
        rolled = np.take_along_axis(resp, idx, axis=0)
        spread = np.sqrt((w[:, None, None] * (peak[None] - rolled) ** 2).sum(axis=0) / w.sum())
        cf = spread / (peak + config.eps)
        th = k.astype(np.float64)
        if config.subbin and n >= 3:
            th = th + parabola_offset(rolled[-1], peak, rolled[1])
        th = wrap_angle(th * np.pi / n)
        if it == 0:
            theta, conf, weight = th, cf, spread
        else:  # keep the more confident estimate per pixel
            theta, conf = np.where(cf > conf, th, theta), np.maximum(cf, conf)
        src = spread / max(np.quantile(spread, 0.99), 1e-12)
    mask = np.ones(gray.shape, bool) if mask is None else np.asarray(mask, dtype=bool)
    if config.smoothing:
        k = blur_size(config.smoothing)
        taps = cv2.getGaussianKernel(k, config.smoothing, cv2.CV_64F)[:, 0]
        w = weight * mask
        blur = [
            cv2.sepFilter2D(v, cv2.CV_64F, taps, taps, borderType=cv2.BORDER_REFLECT_101)
            for v in (w * np.cos(2 * theta), w * np.sin(2 * theta), w)
        ]
        coherence = np.hypot(blur[0], blur[1]) / np.maximum(blur[2], 1e-12)
        coherence = np.where(blur[2] > 0, np.minimum(coherence, 1.0), 0.0)
        theta = wrap_angle(0.5 * np.arctan2(blur[1], blur[0]))
        conf = conf * coherence
    return np.where(mask, theta, np.nan), np.where(mask, conf, 0.0)
