"""Strand-level augmentation for training the strand-VAE on more than the recipes.

Real strands bend, wave and curl in ways no recipe grows. Each augmentation
below is applied to a random share of a training batch, with a
``torch.Generator`` so a resumed run draws the same batches:

* **bend**: a smooth random warp that turns every segment about one axis by
  an angle varying slowly along the strand (segment lengths are kept);
* **scale**: the whole strand times a factor (lengths up to
  :data:`MAX_LENGTH`; a curl's radius scales with it);
* **curl**: a helix or a planar wave added in a frame that follows the
  strand, with a radius ramping in from the root, then resampled evenly by
  arc length as the data are.

All inputs and outputs are root-relative strands ``(B, L, 3)`` in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

MAX_LENGTH = 0.9  # longest strand the scale augmentation makes, m


@dataclass
class AugmentConfig:
    bend: float = 0.4  # share of strands bent
    bend_angle: float = 0.6  # largest bend amplitude, rad
    scale: float = 0.3  # share of strands scaled
    scale_range: tuple[float, float] = (0.6, 1.8)  # log-uniform factor range
    curl: float = 0.25  # share of strands given a helix or wave
    curl_radius: tuple[float, float] = (0.001, 0.008)  # m
    curl_pitch: tuple[float, float] = (0.01, 0.09)  # arc length per turn, m

    def active(self) -> bool:
        return self.bend > 0 or self.scale > 0 or self.curl > 0


def _uniform(n: int, lo: float, hi: float, gen: torch.Generator | None) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=gen, dtype=torch.float64)


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp(min=1e-12)


def arc_length(strands: torch.Tensor) -> torch.Tensor:
    """``(B, L)`` arc length from the root."""
    seg = (strands[:, 1:] - strands[:, :-1]).norm(dim=-1)
    return torch.cat([torch.zeros_like(seg[:, :1]), seg.cumsum(1)], dim=1)


def resample_uniform(strands: torch.Tensor) -> torch.Tensor:
    """``strands (B, L, 3)`` resampled to ``L`` points evenly spaced by arc
    length (the spacing of the training data), by linear interpolation."""
    b, length = strands.shape[:2]
    s = arc_length(strands)
    target = torch.linspace(0.0, 1.0, length, dtype=s.dtype)[None] * s[:, -1:]
    i = torch.searchsorted(s.contiguous(), target.contiguous()).clamp(1, length - 1)
    s0, s1 = s.gather(1, i - 1), s.gather(1, i)
    w = ((target - s0) / (s1 - s0).clamp(min=1e-12)).clamp(0.0, 1.0)[..., None]
    idx = i[..., None].expand(b, length, 3)
    p0, p1 = strands.gather(1, idx - 1), strands.gather(1, idx)
    return p0 + w * (p1 - p0)


def bend(strands: torch.Tensor, angle: torch.Tensor, gen: torch.Generator | None) -> torch.Tensor:
    """Turn each segment of ``strands (B, L, 3)`` about a random axis by
    ``angle (B,)`` times a slow oscillation of 0.3-1.5 cycles per strand that
    is 0 at the root (Rodrigues' formula; segment lengths are kept)."""
    b, length = strands.shape[:2]
    seg = strands[:, 1:] - strands[:, :-1]
    axis = _unit(torch.randn(b, 3, generator=gen, dtype=strands.dtype))
    cycles = _uniform(b, 0.3, 1.5, gen).to(strands.dtype)
    phase = _uniform(b, 0.0, 2 * math.pi, gen).to(strands.dtype)
    t = torch.linspace(0.0, 1.0, length - 1, dtype=strands.dtype)[None]
    phi = angle[:, None] * (torch.sin(2 * math.pi * cycles[:, None] * t + phase[:, None])
                            - torch.sin(phase[:, None]))  # fmt: skip
    k = axis[:, None].expand_as(seg)
    c, s = torch.cos(phi)[..., None], torch.sin(phi)[..., None]
    dot = (k * seg).sum(-1, keepdim=True)
    rotated = seg * c + torch.cross(k, seg, dim=-1) * s + k * dot * (1 - c)
    return torch.cat([strands[:, :1], strands[:, :1] + rotated.cumsum(1)], dim=1)


def add_curl(
    strands: torch.Tensor,
    radius: torch.Tensor,
    pitch: torch.Tensor,
    helix: torch.Tensor,
    gen: torch.Generator | None,
) -> torch.Tensor:
    """Add a helix (``helix`` True) or planar wave of ``radius (B,)`` and
    ``pitch (B,)`` metres to ``strands (B, L, 3)``, in a frame built from the
    strand's smoothed tangent and a reference perpendicular to its chord;
    the radius ramps in over the first 3 cm."""
    b, length = strands.shape[:2]
    s = arc_length(strands)
    # tangent of the strand smoothed over about 9 points, so the frame follows
    # the strand's course rather than any curl it already has
    pad = torch.cat([strands[:, :1].expand(b, 4, 3), strands, strands[:, -1:].expand(b, 4, 3)], 1)
    smooth = pad.unfold(1, 9, 1).mean(-1)
    tangent = _unit(torch.gradient(smooth, dim=1)[0])
    chord = _unit(strands[:, -1] - strands[:, 0] + 1e-9)
    ref = _unit(torch.cross(chord, torch.randn(b, 3, generator=gen, dtype=strands.dtype), dim=-1))
    r = _unit(ref[:, None] - (ref[:, None] * tangent).sum(-1, keepdim=True) * tangent)
    q = torch.cross(tangent, r, dim=-1)
    phase = _uniform(b, 0.0, 2 * math.pi, gen).to(strands.dtype)
    ramp = (s / 0.03).clamp(max=1.0)
    ramp = ramp * ramp * (3 - 2 * ramp)
    phi = 2 * math.pi * s / pitch[:, None] + phase[:, None]
    off = (radius[:, None] * ramp)[..., None] * (
        (torch.cos(phi) - torch.cos(phase[:, None]))[..., None] * r
        + torch.where(helix[:, None], torch.sin(phi), torch.zeros_like(phi))[..., None] * q
    )
    return strands + off


def augment_strands(
    strands: torch.Tensor, cfg: AugmentConfig, gen: torch.Generator | None = None
) -> torch.Tensor:
    """Root-relative strands ``(B, L, 3)`` -> augmented strands, same shape.

    Each strand is bent, scaled and curled independently with the shares of
    ``cfg``; the others are returned unchanged.
    """
    if strands.ndim != 3 or strands.shape[-1] != 3:
        raise ValueError(f"strands must be (B, L, 3), got {tuple(strands.shape)}")
    b = strands.shape[0]
    out = strands.clone()
    pick = torch.rand(3, b, generator=gen)
    sel = pick[0] < cfg.bend
    if sel.any():
        angle = _uniform(int(sel.sum()), 0.0, cfg.bend_angle, gen).to(out.dtype)
        out[sel] = bend(out[sel], angle, gen)
    sel = pick[1] < cfg.scale
    if sel.any():
        lo, hi = (math.log(v) for v in cfg.scale_range)
        factor = torch.exp(_uniform(int(sel.sum()), lo, hi, gen)).to(out.dtype)
        length = arc_length(out[sel])[:, -1].clamp(min=1e-6)
        factor = torch.minimum(factor, (MAX_LENGTH / length).clamp(min=1.0))
        out[sel] = out[sel] * factor[:, None, None]
    sel = pick[2] < cfg.curl
    if sel.any():
        n = int(sel.sum())
        radius = torch.exp(_uniform(n, *(math.log(v) for v in cfg.curl_radius), gen))
        pitch = torch.exp(_uniform(n, *(math.log(v) for v in cfg.curl_pitch), gen))
        # a curl tighter than a few radii per turn folds onto itself
        pitch = torch.maximum(pitch, 4 * radius)
        helix = torch.rand(n, generator=gen) < 0.7
        curled = add_curl(out[sel], radius.to(out.dtype), pitch.to(out.dtype), helix, gen)
        out[sel] = resample_uniform(curled)
    return out
