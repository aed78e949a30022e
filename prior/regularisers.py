"""Regularisation terms of the priors' parameters: pure functions of tensors.

Each prior (:mod:`prior.protocol`) combines some of these with its own
weights in ``hairstyle_regulariser`` / ``strand_regulariser``; the
reconstruction adds the result to its image loss.
"""

from __future__ import annotations

import torch

__all__ = [
    "code_prior",
    "latent_prior",
    "latent_smoothness",
    "guide_code_regulariser",
    "point_regulariser",
]


def code_prior(u: torch.Tensor) -> torch.Tensor:
    """``‖u‖² / D`` averaged over codes: ``u (B, D)`` is the hairstyle code in
    standard units (``(h - mean) / std``), so a typical sample scores ~1."""
    return u.square().mean()


def latent_prior(z: torch.Tensor) -> torch.Tensor:
    """``‖z‖²`` of strand codes ``z (..., D)``, averaged over strands and channels."""
    return z.square().mean()


def latent_smoothness(latent_map: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean squared difference of horizontally and vertically neighbouring codes
    of a latent-map ``(B, C, H, W)`` where both texels are ``valid (H, W)``."""
    if latent_map.ndim != 4 or valid.shape != latent_map.shape[-2:]:
        raise ValueError("latent_map must be (B, C, H, W) and valid (H, W)")
    v = valid.to(latent_map.dtype)
    dx = (latent_map[..., :, 1:] - latent_map[..., :, :-1]).square().mean(1)
    dy = (latent_map[..., 1:, :] - latent_map[..., :-1, :]).square().mean(1)
    wx, wy = v[:, 1:] * v[:, :-1], v[1:, :] * v[:-1, :]
    return ((dx * wx).sum() + (dy * wy).sum()) / (
        latent_map.shape[0] * (wx.sum() + wy.sum()).clamp_min(1.0)
    )


def guide_code_regulariser(
    z: torch.Tensor,
    present: torch.Tensor,
    texels: torch.Tensor,
    latent_weight: float,
    smoothness_weight: float,
) -> torch.Tensor:
    """``latent_weight · ‖z‖²`` over the present guides plus ``smoothness_weight`` ·
    :func:`latent_smoothness` of their codes on the 24 x 32 map: per-guide codes
    ``z (T, D)``, ``present (T,)``, ``texels (T, 2)``."""
    from prior.head import GUIDE_RES
    from prior.protocol import latent_map

    valid = torch.zeros(*GUIDE_RES, dtype=torch.bool, device=z.device)
    valid[texels[:, 0], texels[:, 1]] = present
    lmap = latent_map(z[None], texels)
    return latent_weight * latent_prior(z[present]) + smoothness_weight * latent_smoothness(
        lmap, valid
    )


def point_regulariser(pts: torch.Tensor) -> torch.Tensor:
    """Bending (second differences) and stretching (unequal segments) of
    strands ``pts (T, L, 3)``, metres² per point."""
    if pts.ndim != 3 or pts.shape[-1] != 3:
        raise ValueError(f"pts must be (T, L, 3), got {tuple(pts.shape)}")
    seg = pts[:, 1:] - pts[:, :-1]
    bend = (seg[:, 1:] - seg[:, :-1]).square().sum(-1).mean()
    lens = seg.norm(dim=-1)
    stretch = (lens - lens.mean(1, keepdim=True)).square().mean()
    return bend + stretch
