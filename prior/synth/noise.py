"""Deterministic noise that depends on where a root is, not on its index.

Every random quantity of a synthetic strand is a function of (seed, stream,
root UV), so the guide set, the dense set and any random root set of the same
groom agree with each other wherever their roots coincide or are close.
"""

from __future__ import annotations

import numpy as np

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser on a uint64 array."""
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


def hash_uniform(keys: np.ndarray, seed: int, stream: int, count: int = 1) -> np.ndarray:
    """Uniform [0, 1) values from integer keys.

    Args:
        keys: ``(...,)`` integer array (e.g. :func:`uv_keys`).
        seed, stream: select independent sequences.
        count: values per key.

    Returns:
        ``(..., count)`` float64.
    """
    with np.errstate(over="ignore"):
        base = _mix(
            np.asarray(keys, dtype=np.uint64) ^ _mix(np.uint64(seed) * _GOLDEN + np.uint64(stream))
        )
        out = [_mix(base + np.uint64(i + 1) * _GOLDEN) for i in range(count)]
    return (np.stack(out, axis=-1) >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def uv_keys(uv: np.ndarray) -> np.ndarray:
    """``(...,)`` uint64 keys of UV positions quantised to 2^-20."""
    q = np.clip(np.round(np.asarray(uv, dtype=np.float64) * (1 << 20)), 0, (1 << 21) - 1)
    q = q.astype(np.uint64)
    return (q[..., 0] << np.uint64(21)) | q[..., 1]


def hash_normal(keys: np.ndarray, seed: int, stream: int, count: int = 1) -> np.ndarray:
    """Standard normal values from integer keys (Box-Muller), ``(..., count)``."""
    u = hash_uniform(keys, seed, stream, 2 * count)
    r = np.sqrt(-2.0 * np.log(np.maximum(u[..., :count], 1e-300)))
    return r * np.cos(2.0 * np.pi * u[..., count:])


def smooth_noise(points: np.ndarray, seed: int, stream: int, wavelength: float) -> np.ndarray:
    """A smooth random field of zero mean and unit variance over 3-D space.

    A sum of 16 random plane waves with wavelengths around ``wavelength``
    (metres); evaluated at ``points (..., 3)`` -> ``(...,)``.
    """
    rng = np.random.default_rng([seed, stream, 7919])
    dirs = rng.normal(size=(16, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    freq = 2 * np.pi / (wavelength * rng.uniform(0.6, 1.6, size=16))
    phase = rng.uniform(0, 2 * np.pi, size=16)
    arg = np.asarray(points, dtype=np.float64) @ (dirs * freq[:, None]).T + phase
    return np.sin(arg).sum(axis=-1) * np.sqrt(2.0 / 16)
