"""Settings of the orientation filter and the angle helpers every part shares.

Angles are the undirected strand angles of SPEC §2: theta in [0, pi) from
image +x towards +y (down).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
import torch

from prior import GroomfitError

__all__ = [
    "CONFIDENT",
    "LUMA",
    "OrientationConfig",
    "angular_error_deg",
    "bank_angles",
    "is_int",
    "is_real",
    "wrap_angle",
]

CONFIDENT = 0.5
"""Recommended confidence threshold: pixels with ``conf >= CONFIDENT`` are reliable."""

LUMA = (0.299, 0.587, 0.114)  # Rec. 601, RGB order


def is_int(value) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class OrientationConfig:
    """Parameters of the filter bank and of the orientation estimate.

    Attributes:
        n_orient: orientations in the bank, spread over [0, pi) (2..180).
            32 gives 5.6 degree bins; sub-bin refinement brings the error well
            below that.
        wavelength: Gabor wavelength lambda in pixels (stripe period the bank
            is tuned to; Chai et al. 2012 use 4).
        sigma: Gaussian sigma across the strand, pixels (Chai: 1.8).
        gamma: spatial aspect ratio; the sigma along the strand is
            ``sigma / gamma`` (Chai: 0.75, i.e. 2.4 px).
        ksize: odd kernel size in pixels; 0 picks ``2 ceil(3 sigma / gamma) + 1``
            (17 for the defaults).
        response: ``"energy"`` (quadrature pair, default) or ``"even"``; see
            the module docstring.
        subbin: refine the argmax by a parabola through the log responses of
            the peak bin and its two neighbours (a Gaussian fit of the tuning
            curve; on clean stripes the error drops from ~1.4 degrees, the
            quantisation of 32 bins, to ~0.01 degrees).
        iterations: extra passes that re-filter the confidence map
            (Chai et al. 2012). 0 by default: see benchmarks/ORIENTATION.md.
        eps: contrast floor of the confidence, in response units (contrast
            amplitude of an image in [0, 1]).
        smoothing: sigma (pixels) of a Gaussian smoothing of the result in
            doubled-angle space, weighted by the first pass's unnormalised
            confidence (image contrast) and the hair mask; the confidence is then multiplied by the local
            coherence ``|sum w e^{2 i theta}| / sum w``. 0 is the plain
            per-pixel argmax of SPEC §3.7; the default 2 px lowers the error
            on synthetic hair and on every rendered capture measured, at
            equal coverage of confident pixels (benchmarks/ORIENTATION.md).
    """

    n_orient: int = 32
    wavelength: float = 4.0
    sigma: float = 1.8
    gamma: float = 0.75
    ksize: int = 0
    response: str = "energy"
    subbin: bool = True
    iterations: int = 0
    eps: float = 0.005
    smoothing: float = 2.0

    def __post_init__(self) -> None:
        if not is_int(self.n_orient):
            raise GroomfitError(f"n_orient must be an integer, got {self.n_orient!r}")
        if not 2 <= self.n_orient <= 180:
            raise GroomfitError(f"n_orient must be in 2..180, got {self.n_orient}")
        for name in ("wavelength", "sigma", "gamma"):
            value = getattr(self, name)
            if not (is_real(value) and math.isfinite(value) and value > 0):
                raise GroomfitError(f"{name} must be a positive number, got {value!r}")
        if not is_int(self.ksize) or self.ksize < 0:
            raise GroomfitError(f"ksize must be 0 (auto) or an odd size >= 3, got {self.ksize!r}")
        if self.ksize and (self.ksize < 3 or self.ksize % 2 == 0):
            raise GroomfitError(f"ksize must be 0 (auto) or an odd size >= 3, got {self.ksize}")
        if not isinstance(self.subbin, bool | np.bool_):
            raise GroomfitError(f"subbin must be True or False, got {self.subbin!r}")
        if self.response not in ("energy", "even"):
            raise GroomfitError(f"response must be 'energy' or 'even', got {self.response!r}")
        if not is_int(self.iterations) or not 0 <= self.iterations <= 10:
            raise GroomfitError(f"iterations must be in 0..10, got {self.iterations!r}")
        if not (is_real(self.eps) and math.isfinite(self.eps) and self.eps >= 0):
            raise GroomfitError(f"eps must be a number >= 0, got {self.eps!r}")
        if not (is_real(self.smoothing) and 0 <= self.smoothing <= 50):
            raise GroomfitError(f"smoothing must be a sigma in 0..50 px, got {self.smoothing!r}")

    @property
    def footprint(self) -> float:
        """The sigma (pixels) of the region along a strand whose hair one
        measured orientation stands for: the Gabor envelope's along the strand
        (``sigma / gamma``) and the smoothing's, combined."""
        return math.hypot(self.sigma / self.gamma, self.smoothing)

    @property
    def kernel_size(self) -> int:
        """The odd kernel size actually used (pixels)."""
        if self.ksize:
            return int(self.ksize)
        return 2 * math.ceil(3.0 * self.sigma / self.gamma) + 1


def bank_angles(n_orient: int) -> np.ndarray:
    """``(n_orient,)`` strand angles of the bank, ``i * pi / n_orient`` (radians)."""
    return np.arange(n_orient) * (np.pi / n_orient)


def angular_error_deg(a, b):
    """Undirected angle between orientations ``a`` and ``b`` (radians), in degrees.

    Works element-wise on numpy arrays, torch tensors or floats; the result is
    in [0, 90] and NaN where either input is NaN.
    """
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        a, b = torch.as_tensor(a), torch.as_tensor(b)
        d = torch.remainder(a - b, math.pi)
        return torch.rad2deg(torch.minimum(d, math.pi - d))
    d = np.remainder(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64), np.pi)
    return np.degrees(np.minimum(d, np.pi - d))


def wrap_angle(theta):
    """``theta`` modulo pi, strictly below pi in its own dtype (float32 pi rounds up)."""
    if isinstance(theta, torch.Tensor):
        t = torch.remainder(theta, math.pi)
        return torch.where(t >= math.pi, torch.zeros_like(t), t)
    t = np.remainder(theta, np.pi).astype(theta.dtype, copy=False)
    return np.where(t >= np.pi, np.zeros_like(t), t)
