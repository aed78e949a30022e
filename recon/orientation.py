"""2D hair orientation and confidence maps from a bank of Gabor filters.

The method of Paris et al. 2004 / Chai et al. 2012: filter the grayscale image
with ``n_orient`` oriented Gabor kernels, take the orientation of the strongest
response per pixel (refined between bins), and measure how peaked the response
is over the bank. By default the result is then smoothed over ~2 px in
doubled-angle space and the confidence multiplied by the local coherence
(``OrientationConfig.smoothing``; 0 gives the plain per-pixel argmax).

* :func:`gabor_bank` -- the ``(n_orient, 1, k, k)`` even and odd kernels.
* :func:`filter_responses` -- batched torch responses ``(B, n_orient, H, W)``
  (``conv2d``; CPU or CUDA, the device of the input).
* :func:`orientation_from_responses` -- argmax, sub-bin refinement, confidence.
* :func:`orientation_maps` -- the whole path for a batch of views, masked,
  a few views at a time.
* :func:`reference_responses` / :func:`reference_orientation` -- the OpenCV
  reference (``cv2.getGaborKernel`` + ``cv2.filter2D``, numpy post-processing)
  the torch path is tested against.
* :func:`orientation_preview`, :func:`save_orientation`,
  :func:`load_orientation`, :func:`angular_error_deg`.

Convention (SPEC §2): theta in [0, pi) is the undirected angle of the *strand*
from image +x towards +y (down, the row index): a horizontal strand is 0, a
vertical one pi/2, one running from pixel (x, y) = (0, 0) to (10, 10) is pi/4.
OpenCV's ``getGaborKernel`` ``theta`` is the direction of the stripe *normal*,
so bank entry ``i`` (strand angle ``i * pi / n``) is OpenCV's
``theta = i * pi / n + pi / 2``.

Kernel (pixel offsets ``(x, y)`` from the kernel centre, x right, y down)::

    u = x cos(a) + y sin(a)        # across the strand, a = strand angle + pi/2
    v = -x sin(a) + y cos(a)       # along the strand
    envelope = exp(-(u^2 + gamma^2 v^2) / (2 sigma^2))
    even = envelope * cos(2 pi u / lambda) - mean       # zero DC
    odd  = envelope * sin(2 pi u / lambda)              # == OpenCV psi = pi/2

Each kernel is divided by its gain to a matched unit-amplitude sinusoid, so a
response of 1 means "stripes of contrast amplitude 1" (images are in [0, 1]).
``even`` equals OpenCV's ``psi = 0`` kernel minus its mean, ``odd`` equals
OpenCV's ``psi = pi/2`` kernel exactly (OpenCV stores kernels point-mirrored,
which leaves ``even`` unchanged and, with the sin/cos phase shift, makes
``odd`` come out as written).

Response (``OrientationConfig.response``):

* ``"energy"`` (default): ``sqrt(even^2 + odd^2)``, the local energy of the
  quadrature pair. It does not depend on where in a strand's cross-section
  the pixel lies (crest, flank, gap), so the orientation is as good between
  strands as on them; measured on synthetic hair (benchmarks/ORIENTATION.md)
  it is the more accurate choice.
* ``"even"``: ``|even|`` as in Chai et al. 2012; half the convolutions, but
  the response nearly vanishes on a strand's flanks and the orientation there
  is noisier.

Confidence (normalised Paris et al. 2004): with ``F_i`` the responses,
``k`` the argmax and ``d_i`` the undirected angle between bin ``i`` and bin
``k`` (radians)::

    conf = sqrt(sum_i d_i^2 (F_k - F_i)^2 / sum_i d_i^2) / (F_k + eps)

It lies in [0, 1): 0 for a flat response (no preferred orientation) and near
1 only if every other orientation responds with nothing. Dividing by ``F_k``
makes it independent of contrast, and ``eps`` (response units, i.e. contrast
amplitude) makes it fall to 0 where there is no texture at all. Clean stripes
or strands score 0.8-0.97; white noise (no structure, but oriented at the
filter's scale by chance) has a median of 0.35-0.5 before smoothing, and the
smoothing's coherence factor lowers it further, since noise orientations are
incoherent. Pixels with ``conf >= CONFIDENT`` (0.5) are "confident"; the
benchmark (benchmarks/ORIENTATION.md) sweeps the threshold on synthetic hair
and on rendered captures: error falls and coverage shrinks as it rises, with
no sharp knee, so 0.5 is a middle choice (0.3-0.4 for more coverage, 0.6-0.7
for fewer, cleaner pixels).

Iterative refinement (Chai et al. 2012): each of ``iterations`` extra passes
filters the previous pass's unnormalised confidence (the numerator above,
scaled to a 99th percentile of 1 per view) with the same bank; each pixel keeps
the estimate of the pass in which it was most confident (plain replacement,
as in the paper, was worse in every measured case). With the energy response
one pass lowers the mean error by ~25 % (it fixes gross errors) but not the
median, at twice the time (benchmarks/ORIENTATION.md), so the default is 0.

Image borders are reflected (``BORDER_REFLECT_101``): within ``ksize // 2``
pixels of the image edge the filters see a mirrored image, and on the edge row
itself theta and pi - theta respond identically.

Threads: on a shared CPU, torch's OpenMP threads spin while they wait for each
other; set ``OMP_WAIT_POLICY=PASSIVE`` before importing torch (or use one
thread), see the benchmark.
"""

from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from kornia.filters import filter2d_separable, get_gaussian_kernel1d

from prior import GroomfitError
from prior.formats.common import FormatError, atomic_output

__all__ = [
    "CONFIDENT",
    "OrientationConfig",
    "angular_error_deg",
    "bank_angles",
    "filter_responses",
    "gabor_bank",
    "load_orientation",
    "orientation_from_responses",
    "orientation_maps",
    "orientation_preview",
    "reference_orientation",
    "reference_responses",
    "save_orientation",
    "to_gray",
]

CONFIDENT = 0.5
"""Recommended confidence threshold: pixels with ``conf >= CONFIDENT`` are reliable."""

_LUMA = (0.299, 0.587, 0.114)  # Rec. 601, RGB order


def _is_int(value) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _is_real(value) -> bool:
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
        if not _is_int(self.n_orient):
            raise GroomfitError(f"n_orient must be an integer, got {self.n_orient!r}")
        if not 2 <= self.n_orient <= 180:
            raise GroomfitError(f"n_orient must be in 2..180, got {self.n_orient}")
        for name in ("wavelength", "sigma", "gamma"):
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value) and value > 0):
                raise GroomfitError(f"{name} must be a positive number, got {value!r}")
        if not _is_int(self.ksize) or self.ksize < 0:
            raise GroomfitError(f"ksize must be 0 (auto) or an odd size >= 3, got {self.ksize!r}")
        if self.ksize and (self.ksize < 3 or self.ksize % 2 == 0):
            raise GroomfitError(f"ksize must be 0 (auto) or an odd size >= 3, got {self.ksize}")
        if not isinstance(self.subbin, bool | np.bool_):
            raise GroomfitError(f"subbin must be True or False, got {self.subbin!r}")
        if self.response not in ("energy", "even"):
            raise GroomfitError(f"response must be 'energy' or 'even', got {self.response!r}")
        if not _is_int(self.iterations) or not 0 <= self.iterations <= 10:
            raise GroomfitError(f"iterations must be in 0..10, got {self.iterations!r}")
        if not (_is_real(self.eps) and math.isfinite(self.eps) and self.eps >= 0):
            raise GroomfitError(f"eps must be a number >= 0, got {self.eps!r}")
        if not (_is_real(self.smoothing) and 0 <= self.smoothing <= 50):
            raise GroomfitError(f"smoothing must be a sigma in 0..50 px, got {self.smoothing!r}")

    @property
    def kernel_size(self) -> int:
        """The odd kernel size actually used (pixels)."""
        if self.ksize:
            return int(self.ksize)
        return 2 * math.ceil(3.0 * self.sigma / self.gamma) + 1


# ----------------------------------------------------------------------------- angles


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


# ----------------------------------------------------------------------------- kernels


def _kernel_grid(config: OrientationConfig):
    """Envelope, across-strand coordinate u for every bank angle: ``(n, k, k)`` float64."""
    half = config.kernel_size // 2
    y, x = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float64)
    a = bank_angles(config.n_orient)[:, None, None] + np.pi / 2  # stripe normal
    u = x * np.cos(a) + y * np.sin(a)
    v = -x * np.sin(a) + y * np.cos(a)
    env = np.exp(-(u**2 + config.gamma**2 * v**2) / (2.0 * config.sigma**2))
    return env, u


def _normalise(even: np.ndarray, odd: np.ndarray, u: np.ndarray, wavelength: float):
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
    env, u = _kernel_grid(config)
    w = 2.0 * np.pi * u / config.wavelength
    even, odd = _normalise(env * np.cos(w), env * np.sin(w), u, config.wavelength)
    out = (torch.as_tensor(k[:, None], dtype=dtype, device=device) for k in (even, odd))
    return tuple(out)


# ----------------------------------------------------------------------------- torch path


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
    return _valid_responses(F.pad(gray, (p, p, p, p), mode="reflect"), config, bank)


def _valid_responses(padded: torch.Tensor, config: OrientationConfig, bank) -> torch.Tensor:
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


def _distance_weights(n: int) -> np.ndarray:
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
    theta, conf, _ = _orient(resp, config or OrientationConfig())
    return theta, conf


def _orient(resp: torch.Tensor, config: OrientationConfig):
    """``(theta, conf, spread)``; spread is Paris et al.'s unnormalised variance (response units)."""
    n = resp.shape[1]
    peak, k = resp.max(dim=1)  # (B, H, W)
    w = _distance_weights(n)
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
        theta = theta + _parabola_offset(lo, peak, hi)
    return _wrap(theta * (math.pi / n)), conf, spread


def _wrap(theta):
    """``theta`` modulo pi, strictly below pi in its own dtype (float32 pi rounds up)."""
    if isinstance(theta, torch.Tensor):
        t = torch.remainder(theta, math.pi)
        return torch.where(t >= math.pi, torch.zeros_like(t), t)
    t = np.remainder(theta, np.pi).astype(theta.dtype, copy=False)
    return np.where(t >= np.pi, np.zeros_like(t), t)


def _parabola_offset(lo, mid, hi):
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


# ----------------------------------------------------------------------------- inputs


def to_gray(images, device=None) -> torch.Tensor:
    """Validated ``(B, H, W)`` float32 grayscale in [0, 1] from a batch of images.

    Args:
        images: ``(B, H, W)`` gray or ``(B, H, W, C)`` with C = 1, 3 (RGB) or
            4 (RGBA, alpha ignored); numpy or torch; uint8 (/255), uint16
            (/65535) or float (taken as [0, 1]). A sequence of ``(H, W[, C])``
            arrays of one size is stacked. Colour is converted with Rec. 601
            luma weights in RGB order (BGR input gives nearly the same map).
        device: for numpy input (default CPU); torch input keeps its device.
    """
    if isinstance(images, list | tuple):
        if not images:
            raise GroomfitError("no images given")
        shapes = {tuple(np.shape(im)) for im in images}
        if len(shapes) > 1:
            raise GroomfitError(f"images differ in size: {sorted(shapes)}")
        images = (torch.stack if isinstance(images[0], torch.Tensor) else np.stack)(images)
    if isinstance(images, np.ndarray):
        if images.dtype not in (np.uint8, np.uint16) and images.dtype.kind != "f":
            raise GroomfitError(f"images must be uint8, uint16 or float, got {images.dtype}")
        if images.dtype == np.uint16:
            images = images.astype(np.float32) / 65535.0
        t = torch.from_numpy(np.ascontiguousarray(images))
        t = t.to(device) if device is not None else t
    elif isinstance(images, torch.Tensor):
        t = images.detach()
    else:
        raise GroomfitError(f"images must be a numpy array or torch tensor, got {type(images)}")
    shape = tuple(t.shape)
    if not (t.ndim == 3 or (t.ndim == 4 and shape[-1] in (1, 3, 4))):
        raise GroomfitError(f"images must be (B, H, W) or (B, H, W, 1|3|4), got {shape}")
    if t.numel() == 0:
        raise GroomfitError(f"images are empty, shape {shape}")
    if t.dtype == torch.uint8:
        t = t.float() / 255.0
    elif t.dtype == torch.uint16:
        t = t.float() / 65535.0
    elif t.is_floating_point():
        t = t.float()
        if not torch.isfinite(t).all():
            raise GroomfitError("images contain NaN or infinite values")
    else:
        raise GroomfitError(f"images must be uint8, uint16 or float, got {t.dtype}")
    if t.ndim == 4:
        if t.shape[-1] == 1:
            t = t[..., 0]
        else:
            luma = torch.tensor(_LUMA, dtype=t.dtype, device=t.device)
            t = t[..., :3] @ luma
    return t.contiguous()


def _to_masks(masks, shape: tuple[int, int, int], device) -> torch.Tensor:
    """Validated ``(B, H, W)`` bool masks (nonzero / >= 0.5 is hair)."""
    if masks is None:
        return torch.ones(shape, dtype=torch.bool, device=device)
    if isinstance(masks, list | tuple):
        if not masks:
            raise GroomfitError("no masks given")
        masks = (torch.stack if isinstance(masks[0], torch.Tensor) else np.stack)(list(masks))
    if isinstance(masks, np.ndarray):
        if masks.dtype == object or masks.dtype.kind not in "buif":
            raise GroomfitError(f"masks must be bool, integer or float, got {masks.dtype}")
        m = torch.from_numpy(np.ascontiguousarray(masks))
    elif isinstance(masks, torch.Tensor):
        m = masks.detach()
    else:
        raise GroomfitError(f"masks must be a numpy array or torch tensor, got {type(masks)}")
    if tuple(m.shape) != tuple(shape):
        raise GroomfitError(f"masks must be (B, H, W) = {tuple(shape)} like the images, "
                            f"got {tuple(m.shape)}")  # fmt: skip
    m = m.to(device)
    if m.dtype == torch.bool:
        pass
    elif m.is_floating_point():
        if not torch.isfinite(m).all():
            raise GroomfitError("masks contain NaN or infinite values")
        m = m >= 0.5
    else:
        m = m != 0
    empty = (~m.flatten(1).any(dim=1)).nonzero().flatten().tolist()
    if empty:
        raise GroomfitError(f"hair mask of view {empty[0]} is empty ({len(empty)} empty in all)")
    return m


# ----------------------------------------------------------------------------- driver

_TILE_PIXELS_CPU = 1 << 14
_BLUR_PIXELS = 1 << 18  # per smoothing conv (all views): ~40 MB of conv2d buffer on the CPU


def _orient_pass(src: torch.Tensor, config: OrientationConfig, bank, tile_pixels: int):
    """One filtering pass over ``(b, H, W)`` in bands of rows -> theta, conf, spread."""
    b, h, w = src.shape
    p = bank[0].shape[-1] // 2
    padded = F.pad(src[:, None], (p, p, p, p), mode="reflect")
    rows = max(1, min(h, tile_pixels // (b * w)))
    out = [torch.empty_like(src) for _ in range(3)]
    for r in range(0, h, rows):
        band = padded[:, :, r : r + rows + 2 * p]
        for o, v in zip(out, _orient(_valid_responses(band, config, bank), config), strict=True):
            o[:, r : r + rows] = v
    return out


def _orient_views(gray: torch.Tensor, mask, config: OrientationConfig, bank, tile_pixels: int):
    """Orientation and confidence of ``(b, H, W)`` views, with ``config.iterations`` refinements.

    Refinement (Chai et al. 2012): the next pass filters the previous pass's
    spread (unnormalised confidence) scaled to a 99th percentile of 1 per
    view; each pixel keeps the estimate of the pass where it was most confident.
    """
    theta, conf, spread = _orient_pass(gray, config, bank, tile_pixels)
    weight = spread  # image-contrast units: the smoothing weight
    for _ in range(config.iterations):
        scale = _quantile99(spread)
        th, cf, spread = _orient_pass(spread / scale[:, None, None], config, bank, tile_pixels)
        better = cf > conf
        theta = torch.where(better, th, theta)
        conf = torch.where(better, cf, conf)
    if config.smoothing:
        theta, coherence = _smooth(theta, weight * mask, config.smoothing)
        conf = conf * coherence
    return theta, conf


def _quantile99(x: torch.Tensor) -> torch.Tensor:
    """``(b,)`` 99th percentile per view of ``(b, H, W)`` (subsampled past 2^24 pixels)."""
    flat = x.flatten(1)
    step = max(1, math.ceil(flat.shape[1] / (1 << 24)))
    return torch.quantile(flat[:, ::step], 0.99, dim=1).clamp(min=1e-12)


def _blur_size(sigma: float) -> int:
    """Taps of the smoothing Gaussian: ``2 ceil(3 sigma) + 1``."""
    return 2 * math.ceil(3 * sigma) + 1


def _smooth(theta: torch.Tensor, weight: torch.Tensor, sigma: float):
    """Weighted doubled-angle Gaussian smoothing of ``(b, H, W)`` -> (theta, coherence)."""
    # float64 taps rounded once: cv2.getGaussianKernel's (the reference's) float32 taps
    taps = get_gaussian_kernel1d(_blur_size(sigma), sigma, dtype=torch.float64).to(theta)
    p = taps.shape[-1] // 2
    x = torch.stack([weight * torch.cos(2 * theta), weight * torch.sin(2 * theta), weight], 1)
    b, _, h, w = x.shape
    padded = F.pad(x, (p, p, p, p), mode="reflect")
    # bands of rows: conv2d of whole views would build a taps-times-input buffer
    rows = max(1, min(h, _BLUR_PIXELS // (b * w)))
    for r in range(0, h, rows):
        band = padded[:, :, r : r + rows + 2 * p]
        x[:, :, r : r + rows] = filter2d_separable(band, taps, taps, padding="valid")
    del padded
    vc, vs, ws = x.unbind(1)
    coherence = (torch.hypot(vc, vs) / ws.clamp(min=1e-12)).clamp(max=1.0)
    return _wrap(0.5 * torch.atan2(vs, vc)), torch.where(ws > 0, coherence, 0.0)


def orientation_maps(
    images,
    masks=None,
    config: OrientationConfig | None = None,
    *,
    batch_size: int = 4,
    device=None,
    tile_pixels: int | None = None,
):
    """Orientation and confidence maps of a batch of views.

    Args:
        images: ``(B, H, W)`` or ``(B, H, W, 1|3|4)``, numpy or torch, uint8 /
            uint16 / float in [0, 1] (see :func:`to_gray`).
        masks: ``(B, H, W)`` hair masks (bool; nonzero integers or float >= 0.5
            also count as hair), or None for "everything is hair". Every
            view's mask must contain hair.
        config: :class:`OrientationConfig` (defaults: 32 orientations,
            lambda 4, sigma 1.8, gamma 0.75, energy, sub-bin).
        batch_size: views filtered per conv2d call.
        device: where numpy input is processed (default CPU); torch input is
            processed on its own device.
        tile_pixels: output pixels per conv2d call (all views of the batch
            together); the views are cut into bands of rows of about this size
            (results do not depend on it). None: 16384 on the CPU (the
            responses of a band, ~2-4 MB, stay in cache: about 2x faster than
            whole views), whole views on CUDA.

    Returns:
        ``(theta, conf)``, each ``(B, H, W)`` float32: theta in [0, pi)
        radians (SPEC §2), NaN outside the mask; confidence in [0, 1), 0
        outside the mask. Torch tensors on the input's device for torch
        input, numpy arrays for numpy input.
    """
    config = config or OrientationConfig()
    if not isinstance(batch_size, int) or batch_size < 1:
        raise GroomfitError(f"batch_size must be a positive integer, got {batch_size!r}")
    if tile_pixels is not None and (not _is_int(tile_pixels) or tile_pixels < 1):
        raise GroomfitError(f"tile_pixels must be a positive integer, got {tile_pixels!r}")
    as_numpy = not isinstance(images, torch.Tensor) and not (
        isinstance(images, list | tuple) and images and isinstance(images[0], torch.Tensor)
    )
    gray = to_gray(images, device=device)
    b, h, w = gray.shape
    reach = max(config.kernel_size // 2, math.ceil(3 * config.smoothing))
    if min(h, w) <= reach:
        raise GroomfitError(
            f"images of {h}x{w} px are too small for {config.kernel_size} px kernels "
            f"and smoothing {config.smoothing} px"
        )
    mask = _to_masks(masks, (b, h, w), gray.device)
    bank = gabor_bank(config, device=gray.device)
    if tile_pixels is None:
        tile_pixels = _TILE_PIXELS_CPU if gray.device.type == "cpu" else 1 << 22
    theta = torch.empty((b, h, w), dtype=torch.float32, device=gray.device)
    conf = torch.empty_like(theta)
    with torch.no_grad():
        for s in range(0, b, batch_size):
            chunk = slice(s, s + batch_size)
            th, cf = _orient_views(gray[chunk], mask[chunk], config, bank, tile_pixels)
            theta[s : s + batch_size] = th
            conf[s : s + batch_size] = cf
    theta = torch.where(mask, theta, torch.full_like(theta, float("nan")))
    conf = torch.where(mask, conf, torch.zeros_like(conf))
    if as_numpy:
        return theta.cpu().numpy(), conf.cpu().numpy()
    return theta, conf


# ----------------------------------------------------------------------------- reference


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
    _, u = _kernel_grid(config)
    out = np.empty((config.n_orient, *gray.shape))
    for i, angle in enumerate(bank_angles(config.n_orient)):
        args = ((k, k), config.sigma, angle + np.pi / 2, config.wavelength, config.gamma)
        even = cv2.getGaborKernel(*args, 0.0, cv2.CV_64F)
        odd = cv2.getGaborKernel(*args, np.pi / 2, cv2.CV_64F)
        even, odd = _normalise(even, odd, u[i], config.wavelength)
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
    w = _distance_weights(n)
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
            th = th + _parabola_offset(rolled[-1], peak, rolled[1])
        th = _wrap(th * np.pi / n)
        if it == 0:
            theta, conf, weight = th, cf, spread
        else:  # keep the more confident estimate per pixel
            theta, conf = np.where(cf > conf, th, theta), np.maximum(cf, conf)
        src = spread / max(np.quantile(spread, 0.99), 1e-12)
    mask = np.ones(gray.shape, bool) if mask is None else np.asarray(mask, dtype=bool)
    if config.smoothing:
        k = _blur_size(config.smoothing)
        taps = cv2.getGaussianKernel(k, config.smoothing, cv2.CV_64F)[:, 0]
        w = weight * mask
        blur = [
            cv2.sepFilter2D(v, cv2.CV_64F, taps, taps, borderType=cv2.BORDER_REFLECT_101)
            for v in (w * np.cos(2 * theta), w * np.sin(2 * theta), w)
        ]
        coherence = np.hypot(blur[0], blur[1]) / np.maximum(blur[2], 1e-12)
        coherence = np.where(blur[2] > 0, np.minimum(coherence, 1.0), 0.0)
        theta = _wrap(0.5 * np.arctan2(blur[1], blur[0]))
        conf = conf * coherence
    return np.where(mask, theta, np.nan), np.where(mask, conf, 0.0)


# ----------------------------------------------------------------------------- preview and I/O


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
    theta = np.where(np.isfinite(theta), _wrap(theta.astype(np.float32)), np.float32(np.nan))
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
