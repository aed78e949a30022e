"""Orientation maps of a batch of views: grayscale and masks in, the bank a few
views and a band of rows at a time, optional refinement passes and smoothing."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from kornia.filters import filter2d_separable, get_gaussian_kernel1d

from prior import GroomfitError
from recon.orientation.config import LUMA, OrientationConfig, is_int, wrap_angle
from recon.orientation.gabor import gabor_bank, orient_responses, valid_responses

__all__ = ["blur_size", "orientation_maps", "to_gray"]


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
            luma = torch.tensor(LUMA, dtype=t.dtype, device=t.device)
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
        for o, v in zip(
            out, orient_responses(valid_responses(band, config, bank), config), strict=True
        ):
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


def blur_size(sigma: float) -> int:
    """Taps of the smoothing Gaussian: ``2 ceil(3 sigma) + 1``."""
    return 2 * math.ceil(3 * sigma) + 1


def _smooth(theta: torch.Tensor, weight: torch.Tensor, sigma: float):
    """Weighted doubled-angle Gaussian smoothing of ``(b, H, W)`` -> (theta, coherence)."""
    # float64 taps rounded once: cv2.getGaussianKernel's (the reference's) float32 taps
    taps = get_gaussian_kernel1d(blur_size(sigma), sigma, dtype=torch.float64).to(theta)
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
    return wrap_angle(0.5 * torch.atan2(vs, vc)), torch.where(ws > 0, coherence, 0.0)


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
    if tile_pixels is not None and (not is_int(tile_pixels) or tile_pixels < 1):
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
