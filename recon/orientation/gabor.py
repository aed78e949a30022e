"""The Gabor bank and its batched torch responses: argmax, sub-bin refinement, confidence.

The kernels and the confidence are defined in :mod:`recon.orientation`.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from prior import GroomfitError
from recon.orientation.config import OrientationConfig, bank_angles, wrap_angle

__all__ = [
    "distance_weights",
    "filter_responses",
    "gabor_bank",
    "kernel_grid",
    "normalise_kernels",
    "orient_responses",
    "orientation_from_responses",
    "parabola_offset",
    "valid_responses",
]


def kernel_grid(config: OrientationConfig):
    """Envelope, across-strand coordinate u for every bank angle: ``(n, k, k)`` float64."""
    half = config.kernel_size // 2
    y, x = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float64)
    a = bank_angles(config.n_orient)[:, None, None] + np.pi / 2  # stripe normal
    u = x * np.cos(a) + y * np.sin(a)
    v = -x * np.sin(a) + y * np.cos(a)
    env = np.exp(-(u**2 + config.gamma**2 * v**2) / (2.0 * config.sigma**2))
    return env, u


def normalise_kernels(even: np.ndarray, odd: np.ndarray, u: np.ndarray, wavelength: float):
    """Zero-DC ``even`` and divide both by their gain to a matched unit sinusoid."""
    even = even - even.mean(axis=(-2, -1), keepdims=True)
    w = 2.0 * np.pi * u / wavelength
    g_even = np.abs((even * np.cos(w)).sum(axis=(-2, -1), keepdims=True))
    g_odd = np.abs((odd * np.sin(w)).sum(axis=(-2, -1), keepdims=True))
    return even / g_even, odd / g_odd


def gabor_bank(config: OrientationConfig | None = None, device=None, dtype=torch.float32):
    """The Gabor bank as conv2d weights.

    Returns:
        ``(even, odd)``: two ``(n_orient, 1, k, k)`` tensors; entry ``i`` is
        tuned to strands at angle ``bank_angles(n)[i]``. Layout: row = y
        (down), column = x (right), centre at ``k // 2``.
    """
    config = config or OrientationConfig()
    env, u = kernel_grid(config)
    w = 2.0 * np.pi * u / config.wavelength
    even, odd = normalise_kernels(env * np.cos(w), env * np.sin(w), u, config.wavelength)
    out = (torch.as_tensor(k[:, None], dtype=dtype, device=device) for k in (even, odd))
    return tuple(out)


def filter_responses(gray: torch.Tensor, config: OrientationConfig | None = None, bank=None):
    """Gabor response magnitudes of a grayscale batch.

    Args:
        gray: ``(B, 1, H, W)`` float tensor (intensities in [0, 1]); its device
            and dtype are used.
        config: the bank parameters.
        bank: optional ``(even, odd)`` from :func:`gabor_bank` to reuse.

    Returns:
        ``(B, n_orient, H, W)`` responses (``>= 0``): the quadrature energy or
        ``|even|``, per ``config.response``. Borders are reflected
        (``BORDER_REFLECT_101``, like ``cv2.filter2D``).
    """
    config = config or OrientationConfig()
    if not isinstance(gray, torch.Tensor) or gray.ndim != 4 or gray.shape[1] != 1:
        raise GroomfitError(f"gray must be a (B, 1, H, W) tensor, got {_describe(gray)}")
    if bank is None:
        bank = gabor_bank(config, device=gray.device, dtype=gray.dtype)
    p = bank[0].shape[-1] // 2
    if min(gray.shape[-2:]) <= p:
        raise GroomfitError(f"images of {tuple(gray.shape[-2:])} px are too small for {2 * p + 1} px kernels")  # fmt: skip
    return valid_responses(F.pad(gray, (p, p, p, p), mode="reflect"), config, bank)


def valid_responses(padded: torch.Tensor, config: OrientationConfig, bank) -> torch.Tensor:
    """Responses of an already padded ``(B, 1, H + k - 1, W + k - 1)`` batch -> ``(B, n, H, W)``."""
    even, odd = (k.to(device=padded.device, dtype=padded.dtype) for k in bank)
    if config.response == "even":
        return F.conv2d(padded, even).abs_()
    n = even.shape[0]
    r = F.conv2d(padded, torch.cat([even, odd]))
    return torch.hypot(r[:, :n], r[:, n:])


def _describe(a) -> str:
    shape = getattr(a, "shape", None)
    return f"{type(a).__name__} of shape {tuple(shape)}" if shape is not None else type(a).__name__


def distance_weights(n: int) -> np.ndarray:
    """``(n,)`` squared undirected distance (radians^2) of bin offset ``j`` from 0."""
    j = np.arange(n)
    return (np.minimum(j, n - j) * (np.pi / n)) ** 2


def orientation_from_responses(resp: torch.Tensor, config: OrientationConfig | None = None):
    """Orientation and confidence from bank responses.

    Args:
        resp: ``(B, n_orient, H, W)`` non-negative responses.
        config: uses ``subbin`` and ``eps``.

    Returns:
        ``(theta, conf)``: ``(B, H, W)`` strand angle in [0, pi) (radians) and
        confidence in [0, 1), both in ``resp``'s dtype and device, unmasked.
    """
    theta, conf, _ = orient_responses(resp, config or OrientationConfig())
    return theta, conf


def orient_responses(resp: torch.Tensor, config: OrientationConfig):
    """``(theta, conf, spread)``; spread is Paris et al.'s unnormalised variance (response units)."""
    n = resp.shape[1]
    peak, k = resp.max(dim=1)  # (B, H, W)
    w = distance_weights(n)
    # sum_i d(i, k)^2 (F_k - F_i)^2 = F_k^2 sum(w) - 2 F_k (W F)_k + (W F^2)_k with
    # W[k, i] = d(i, k)^2: two small GEMMs over all bins, then a gather at the argmax.
    table = torch.as_tensor(w[(np.arange(n)[None] - np.arange(n)[:, None]) % n], dtype=resp.dtype)
    table = table.to(resp.device)
    flat = resp.flatten(2)  # (B, n, HW)
    idx = k.flatten(1)[:, None]  # (B, 1, HW)
    s1 = torch.gather(torch.matmul(table, flat), 1, idx).view_as(peak)
    s2 = torch.gather(torch.matmul(table, flat * flat), 1, idx).view_as(peak)
    num = (peak * peak * float(w.sum()) - 2.0 * peak * s1 + s2).clamp_(min=0.0)
    spread = torch.sqrt(num / float(w.sum()))
    conf = spread / (peak + config.eps)
    theta = k.to(resp.dtype)
    if config.subbin and n >= 3:
        lo = torch.gather(resp, 1, torch.remainder(k - 1, n)[:, None])[:, 0]
        hi = torch.gather(resp, 1, torch.remainder(k + 1, n)[:, None])[:, 0]
        theta = theta + parabola_offset(lo, peak, hi)
    return wrap_angle(theta * (math.pi / n)), conf, spread


def parabola_offset(lo, mid, hi):
    """Vertex of the parabola through ``log`` responses at -1, 0, +1 (in [-0.5, 0.5])."""
    tiny = 1e-12
    if isinstance(mid, torch.Tensor):
        a, b, c = (torch.log(t.clamp(min=tiny)) for t in (lo, mid, hi))
        denom = a - 2 * b + c
        off = torch.where(denom < 0, 0.5 * (a - c) / denom.clamp(max=-tiny), 0.0)
        return off.clamp(-0.5, 0.5)
    a, b, c = (np.log(np.maximum(t, tiny)) for t in (lo, mid, hi))
    denom = a - 2 * b + c
    off = np.where(denom < 0, 0.5 * (a - c) / np.minimum(denom, -tiny), 0.0)
    return np.clip(off, -0.5, 0.5)
