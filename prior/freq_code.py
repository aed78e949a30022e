"""Frequency code of a strand (paper Sec. 3.1).

A strand of 100 points has 99 displacements ``d_i = p_{i+1} - p_i``. They are
cut into N_g = 3 segments of k = 33 displacements; each segment is transformed
with a real FFT per axis, giving f = 17 complex bands. Each complex
coefficient F is stored as its amplitude ``|F|`` and its unit phase vector
``(Re F / |F|, Im F / |F|)``. With the root position given separately, the
code determines the strand exactly.

Memory layout of the 459-vector (the only place it is written down)
--------------------------------------------------------------------
The code is a flattened C-order array of shape ``(3 parts, 3 segments,
3 axes, 17 bands)``::

    index = part * 153 + segment * 51 + axis * 17 + band

* part 0 = amplitude |F| (metres), part 1 = cos of the phase, part 2 = sin;
* segment 0 starts at the root; axis 0, 1, 2 = x, y, z; band 0 = DC.

So ``code[..., :153]`` are all amplitudes, ``code[..., 153:306]`` the
cosines and ``code[..., 306:]`` the sines, each laid out as (segment, axis,
band). Where an amplitude is exactly zero the phase is stored as (1, 0).

Decoding normalises the phase vector, so a network that predicts ``(cos,
sin)`` pairs need not keep them on the unit circle.
"""

from __future__ import annotations

import torch

NUM_POINTS = 100
NUM_SEGMENTS = 3
SEGMENT_SIZE = 33  # ceil((NUM_POINTS - 1) / NUM_SEGMENTS)
NUM_BANDS = SEGMENT_SIZE // 2 + 1  # 17
PART_SIZE = NUM_SEGMENTS * 3 * NUM_BANDS  # 153 values per part
CODE_SIZE = 3 * PART_SIZE  # 459

AMPLITUDE = slice(0, PART_SIZE)
COS = slice(PART_SIZE, 2 * PART_SIZE)
SIN = slice(2 * PART_SIZE, 3 * PART_SIZE)

_PHASE_EPS = 1e-12


def encode(strands: torch.Tensor) -> torch.Tensor:
    """Frequency code of strands.

    Args:
        strands: ``(..., 100, 3)`` points, root first (any float dtype).

    Returns:
        ``(..., 459)`` codes in the layout of this module's docstring. The root
        position is not part of the code; keep ``strands[..., 0, :]``.
    """
    if strands.ndim < 2 or strands.shape[-2:] != (NUM_POINTS, 3):
        raise ValueError(f"strands must be (..., {NUM_POINTS}, 3), got {tuple(strands.shape)}")
    batch = strands.shape[:-2]
    d = strands[..., 1:, :] - strands[..., :-1, :]  # (..., 99, 3)
    d = d.reshape(*batch, NUM_SEGMENTS, SEGMENT_SIZE, 3).transpose(-1, -2)  # (..., 3 seg, 3 ax, 33)
    spec = torch.fft.rfft(d, dim=-1)  # (..., 3, 3, 17) complex
    amp = spec.abs()
    safe = amp > 0
    denom = torch.where(safe, amp, torch.ones_like(amp))
    cos = torch.where(safe, spec.real / denom, torch.ones_like(amp))
    sin = torch.where(safe, spec.imag / denom, torch.zeros_like(amp))
    return torch.stack([amp, cos, sin], dim=-4).reshape(*batch, CODE_SIZE)


def decode(code: torch.Tensor, roots: torch.Tensor) -> torch.Tensor:
    """Strands from frequency codes; differentiable in both arguments.

    Args:
        code: ``(..., 459)`` frequency codes.
        roots: ``(..., 3)`` root positions (broadcast against the code's batch).

    Returns:
        ``(..., 100, 3)`` strand points, point 0 equal to the root.
    """
    if code.shape[-1] != CODE_SIZE:
        raise ValueError(f"code must be (..., {CODE_SIZE}), got {tuple(code.shape)}")
    if roots.shape[-1] != 3:
        raise ValueError(f"roots must be (..., 3), got {tuple(roots.shape)}")
    batch = code.shape[:-1]
    parts = code.reshape(*batch, 3, NUM_SEGMENTS, 3, NUM_BANDS)
    amp, cos, sin = parts.unbind(dim=-4)
    scale = amp * torch.rsqrt(cos * cos + sin * sin + _PHASE_EPS)
    spec = torch.complex(scale * cos, scale * sin)
    d = torch.fft.irfft(spec, n=SEGMENT_SIZE, dim=-1)  # (..., 3 seg, 3 ax, 33)
    d = d.transpose(-1, -2).reshape(*batch, NUM_SEGMENTS * SEGMENT_SIZE, 3)
    zero = torch.zeros_like(d[..., :1, :])
    offsets = torch.cat([zero, d.cumsum(dim=-2)], dim=-2)  # (..., 100, 3)
    return offsets + roots.unsqueeze(-2)


def low_pass(code: torch.Tensor, num_bands: int) -> torch.Tensor:
    """Zero the amplitudes of bands ``>= num_bands`` (phase kept).

    Args:
        code: ``(..., 459)``.
        num_bands: bands kept per segment and axis, 1..17.
    """
    if not 1 <= num_bands <= NUM_BANDS:
        raise ValueError(f"num_bands must be in 1..{NUM_BANDS}")
    parts = code.reshape(*code.shape[:-1], 3, NUM_SEGMENTS, 3, NUM_BANDS)
    keep = torch.arange(NUM_BANDS, device=code.device) < num_bands
    amp = parts[..., 0, :, :, :] * keep
    return torch.cat([amp.unsqueeze(-4), parts[..., 1:, :, :, :]], dim=-4).reshape(code.shape)
