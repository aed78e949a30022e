"""Latent-maps of recipe grooms: the hairstyle-VAE's data (paper Sec. 3.3).

A groom's guide strands, encoded by a frozen strand-VAE, laid out on the
24 x 32 guide map: latent-map ``(G, 64, 24, 32)`` and baldness ``(G, 1, 24,
32)``, with the horizontal-mirror augmentation. Shared by the training
(:mod:`prior.train.hairstyle_vae`) and the held-out evaluation
(:mod:`prior.evaluate`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from prior.hairstyle_vae import MAP_SIZE
from prior.head import GUIDE_RES, template_head
from prior.strand_vae import StrandVAE
from prior.synth.dataset import SplitData


@dataclass
class MapData:
    """Latent-maps ``(G, 64, 24, 32)``, baldness ``(G, 1, 24, 32)``, the
    ground-truth split they came from and each map's (groom, mirrored) source."""

    maps: torch.Tensor
    baldness: torch.Tensor
    split: SplitData
    mirrored: bool


def mirror_split(d: SplitData) -> SplitData:
    """The left/right mirror of every groom: x -> -x, texel (r, c) -> (r, W-1-c)."""
    index = {tuple(t): i for i, t in enumerate(d.texels)}
    perm = np.array([index[(r, GUIDE_RES[1] - 1 - c)] for r, c in d.texels])
    strands = d.strands[:, perm].copy()
    strands[..., 0] *= -1.0
    return SplitData(
        strands, d.present[:, perm], d.baldness[:, :, ::-1].copy(), d.category, d.seeds, d.texels
    )


@torch.no_grad()
def strand_latents(strand_vae: StrandVAE, d: SplitData, batch: int = 16384) -> torch.Tensor:
    """``(G, T, 64)`` strand-VAE means of every present strand (zeros elsewhere)."""
    rel = torch.from_numpy(np.ascontiguousarray(d.strands - d.strands[:, :, :1]))
    flat = rel[torch.from_numpy(d.present)]
    out = []
    for s in range(0, len(flat), batch):
        out.append(strand_vae.encode_strands(flat[s : s + batch])[0])
    z = torch.zeros(d.strands.shape[:2] + (strand_vae.cfg.latent,))
    z[torch.from_numpy(d.present)] = torch.cat(out)
    return z


def to_maps(latents: torch.Tensor, d: SplitData) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-texel latents ``(G, T, C)`` -> latent-maps ``(G, C, 24, 32)`` and baldness ``(G, 1, 24, 32)``."""
    g, _, c = latents.shape
    maps = torch.zeros(g, c, *MAP_SIZE)
    maps[:, :, d.texels[:, 0], d.texels[:, 1]] = latents.transpose(1, 2)
    bald = torch.from_numpy(d.baldness.astype(np.float32))[:, None]
    return maps, bald


def map_data_from_split(d: SplitData, strand_vae: StrandVAE, mirror: bool = False) -> MapData:
    """The latent-maps of a split's grooms (followed by their mirrors with ``mirror``)."""
    maps, bald = to_maps(strand_latents(strand_vae, d), d)
    if mirror:
        md = mirror_split(d)
        m2, b2 = to_maps(strand_latents(strand_vae, md), md)
        maps, bald = torch.cat([maps, m2]), torch.cat([bald, b2])
    return MapData(maps, bald, d, mirror)


def scalp_mask() -> torch.Tensor:
    """``(24, 32)`` float32: 1 on the template head's guide scalp texels."""
    return torch.from_numpy(template_head().scalp(GUIDE_RES).mask.astype(np.float32))
