"""Hairstyle-VAE (paper Sec. 3.3, Table 7): latent-map + baldness <-> a 512-d hairstyle code.

Input ``(B, 65, 24, 32)``: 64 channels of strand-VAE latents at the scalp
texels (zero elsewhere) and one baldness channel. Encoder (Table 7, widths
configurable): three stages of [1x1 conv to ``wide``, 3x3 stride-2 conv,
1x1 conv to ``narrow``] with bilinear-downsampled residuals (24x32 -> 12x16
-> 6x8 -> 3x4), a 3x4 conv to ``2 * latent`` channels at 1x1 and a 1x1 conv
giving mean and log-variance. The decoder mirrors it with transposed
convolutions. Loss Eq. 4: L1 on the latent-map (scalp texels with hair,
in standardised units), a reconstruction term on the baldness map (scalp
texels; binary cross-entropy on logits rather than the paper's L1, which
stalls with a saturated sigmoid: the first run kept predicting "no
baldness" for 1,400 steps), KL with lambda = 0.01 (averaged over the 512
dimensions).

Two training terms go beyond the paper, both aimed at hair that is not in
the training set: ``input_noise`` perturbs the encoder's input (standardised
units, the target stays clean), a denoising objective that teaches the
encoder to map latent-maps slightly off the training manifold (real hair
through the strand-VAE) onto codes the decoder knows; ``sample_pen_weight``
weights the mean depth (mm) inside the head of strands decoded from random
codes (:func:`sample_penetration_mm`), so that the codes the sampler draws,
not only the training grooms' own codes, decode to hair outside the head.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from prior.refine import CLEARANCE
from prior.sdf import penetration_depth

MAP_CHANNELS = 64
MAP_SIZE = (24, 32)


@dataclass
class HairstyleVAEConfig:
    latent: int = 512  # D_h
    strand_latent: int = MAP_CHANNELS  # D_s, channels of the latent-map
    wide: int = 128  # paper: 2048; 128 keeps CPU training in minutes
    narrow: int = 64  # paper: 512
    kl_weight: float = 0.01  # lambda_KL^h (paper Eq. 4)
    baldness_weight: float = 1.0
    # training only: Gaussian noise on the encoder's standardised input
    input_noise: float = 0.25
    # training only: x the mean depth (mm) in the head of random samples' strands;
    # 1.0 slowed the first 600 steps' reconstruction by half, 0.1 kept samples
    # as clear of the head (0.05 % of vertices inside) at a fifth of the cost
    sample_pen_weight: float = 0.1

    def to_dict(self) -> dict:
        return asdict(self)


def _act(x: torch.Tensor) -> torch.Tensor:
    return F.leaky_relu(x, 0.2)


class _Stage(nn.Module):
    """[1x1 -> wide, 3x3 stride-2 conv (or 4x4 stride-2 transposed conv when
    ``up``), 1x1 -> narrow] + a bilinearly resampled residual."""

    def __init__(self, cin: int, wide: int, narrow: int, up: bool = False) -> None:
        super().__init__()
        self.a = nn.Conv2d(cin, wide, 1)
        if up:
            self.b = nn.ConvTranspose2d(wide, wide, 4, stride=2, padding=1)
        else:
            self.b = nn.Conv2d(wide, wide, 3, stride=2, padding=1)
        self.c = nn.Conv2d(wide, narrow, 1)
        self.skip = nn.Conv2d(cin, narrow, 1) if cin != narrow else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.c(_act(self.b(_act(self.a(x)))))
        resampled = F.interpolate(x, size=h.shape[-2:], mode="bilinear", align_corners=False)
        return _act(h + self.skip(resampled))


class HairstyleVAE(nn.Module):
    """``encode(maps) -> (mu, logvar)``, ``decode(h) -> (latent_map, baldness_logits)``."""

    def __init__(self, cfg: HairstyleVAEConfig | None = None) -> None:
        super().__init__()
        self.cfg = c = cfg or HairstyleVAEConfig()
        cin = c.strand_latent + 1
        self.down = nn.ModuleList(
            [
                _Stage(cin, c.wide, c.narrow),
                _Stage(c.narrow, c.wide, c.narrow),
                _Stage(c.narrow, c.wide, c.narrow),
            ]
        )
        self.to_code = nn.Conv2d(c.narrow, 2 * c.latent, (3, 4))
        self.head = nn.Conv2d(2 * c.latent, 2 * c.latent, 1)
        self.from_code = nn.Conv2d(c.latent, 2 * c.latent, 1)
        self.expand = nn.ConvTranspose2d(2 * c.latent, c.narrow, (3, 4))
        self.up = nn.ModuleList([_Stage(c.narrow, c.wide, c.narrow, up=True) for _ in range(3)])
        self.out = nn.Conv2d(c.narrow, cin, 1)
        # per-channel standardisation of the latent-map (training statistics)
        self.register_buffer("map_mean", torch.zeros(c.strand_latent))
        self.register_buffer("map_std", torch.ones(c.strand_latent))
        # Where the training grooms' codes lie (mean and std of their posterior
        # means): sampling draws from this Gaussian, not from N(0, I), which the
        # weakly weighted KL term leaves far from the codes the decoder knows.
        self.register_buffer("code_mean", torch.zeros(c.latent))
        self.register_buffer("code_std", torch.ones(c.latent))

    def set_normalisation(self, latents: torch.Tensor) -> None:
        """From strand latents ``(N, 64)`` of the training set."""
        self.map_mean.copy_(latents.mean(0))
        self.map_std.copy_(latents.std(0).clamp(min=1e-6))

    def set_code_distribution(self, codes: torch.Tensor) -> None:
        """From the posterior means ``(N, 512)`` of the training grooms."""
        self.code_mean.copy_(codes.mean(0))
        self.code_std.copy_(codes.std(0).clamp(min=1e-6))

    def _check(self, latent_map: torch.Tensor, baldness: torch.Tensor) -> None:
        if latent_map.ndim != 4 or latent_map.shape[1:] != (self.cfg.strand_latent, *MAP_SIZE):
            raise ValueError(
                f"latent_map must be (B, {self.cfg.strand_latent}, 24, 32), got {tuple(latent_map.shape)}"
            )
        if baldness.shape != (latent_map.shape[0], 1, *MAP_SIZE):
            raise ValueError(f"baldness must be (B, 1, 24, 32), got {tuple(baldness.shape)}")

    def encode(self, latent_map: torch.Tensor, baldness: torch.Tensor, scalp: torch.Tensor):
        """Latent-map ``(B, 64, 24, 32)``, baldness ``(B, 1, 24, 32)`` (1 = bald) and
        the scalp mask ``(24, 32)`` -> mean, log-variance ``(B, 512)``."""
        self._check(latent_map, baldness)
        m = (latent_map - self.map_mean[:, None, None]) / self.map_std[:, None, None] * scalp
        x = torch.cat([m, baldness * scalp], dim=1)
        for stage in self.down:
            x = stage(x)
        mu, logvar = self.head(_act(self.to_code(x))).flatten(1).chunk(2, dim=1)
        return mu, logvar.clamp(-20.0, 10.0)

    def decode(self, h: torch.Tensor):
        """Hairstyle codes ``(B, 512)`` -> latent-map ``(B, 64, 24, 32)`` and baldness
        logits ``(B, 1, 24, 32)`` (sigmoid > threshold = bald)."""
        if h.ndim != 2 or h.shape[1] != self.cfg.latent:
            raise ValueError(f"h must be (B, {self.cfg.latent}), got {tuple(h.shape)}")
        x = self.expand(_act(self.from_code(h[:, :, None, None])))
        for stage in self.up:
            x = stage(x)
        y = self.out(x)
        m = y[:, :-1] * self.map_std[:, None, None] + self.map_mean[:, None, None]
        return m, y[:, -1:]

    def forward(self, latent_map, baldness, scalp, generator: torch.Generator | None = None,
                sample_eps: torch.Tensor | None = None):  # fmt: skip
        """Reconstruct a batch: ``(latent_map_hat, baldness_logits, mu, logvar)``.

        ``sample_eps (S, latent)``: also decode ``S`` random codes drawn from
        the Gaussian of this batch's posterior means (detached), in the same
        call (one graph, so a DDP wrapper sees every use of the weights); the
        first two outputs then have ``B + S`` rows, the samples last."""
        mu, logvar = self.encode(latent_map, baldness, scalp)
        if self.training:
            eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
            h = mu + eps * torch.exp(0.5 * logvar)
        else:
            h = mu
        if sample_eps is not None:
            if len(mu) < 2:
                raise ValueError("sample_eps needs a batch of at least 2 grooms")
            c = mu.detach()
            h = torch.cat([h, c.mean(0) + c.std(0) * sample_eps.to(c)])
        m, b = self.decode(h)
        return m, b, mu, logvar


def hairstyle_vae_loss(cfg, model, m_hat, b_hat, latent_map, baldness, scalp, mu, logvar) -> dict:
    """Eq. 4 in standardised latent units; every entry is a scalar."""
    hair = scalp * (1 - baldness)  # (B, 1, H, W)
    std = model.map_std[:, None, None]
    rec_m = ((m_hat - latent_map).abs() / std * hair).sum() / (
        hair.sum() * cfg.strand_latent
    ).clamp(min=1)
    # Binary cross-entropy on the logits instead of the paper's L1: L1 on a
    # sigmoid stops learning once the (rare) bald texels saturate towards 0.
    bce = F.binary_cross_entropy_with_logits(b_hat, baldness.expand_as(b_hat), reduction="none")
    rec_b = (bce * scalp).sum() / (scalp.sum() * len(baldness)).clamp(min=1)
    kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(-1)).mean()
    total = rec_m + cfg.baldness_weight * rec_b + cfg.kl_weight * kl / cfg.latent
    return {"latent_map": rec_m, "baldness": rec_b, "kl": kl, "total": total}


def sample_penetration_mm(strand_vae, sample_map: torch.Tensor, sample_logits: torch.Tensor,
                          roots: torch.Tensor, texels: torch.Tensor, sdf,
                          clearance: float = CLEARANCE) -> torch.Tensor:  # fmt: skip
    """Mean depth (mm) inside the head of the strands of decoded samples.

    Args:
        strand_vae: the frozen strand-VAE that decodes the map's latents.
        sample_map: ``(S, 64, 24, 32)`` decoded latent-maps.
        sample_logits: ``(S, 1, 24, 32)`` their baldness logits; each texel's
            depth is weighted by its (detached) probability of hair, since
            bald texels grow no strand.
        roots: ``(P, 3)`` metres and ``texels (P, 2)``: the guide texels to
            grow (a subset of the scalp keeps the term cheap).
        sdf: the head's signed distance (metres, negative inside); depth is
            measured below the surface ``clearance`` metres outside it.

    Returns a scalar, differentiable in ``sample_map``; 0 when no point is in.
    """
    lat = sample_map[:, :, texels[:, 0], texels[:, 1]].transpose(1, 2)  # (S, P, 64)
    strands = strand_vae.decode_strands(lat, roots.expand(len(lat), -1, -1))  # (S, P, 100, 3)
    depth = penetration_depth(sdf, strands[..., 1:, :], clearance).mean(-1) * 1000.0  # (S, P)
    hair = 1.0 - torch.sigmoid(sample_logits[:, 0, texels[:, 0], texels[:, 1]]).detach()
    return (depth * hair).sum() / hair.sum().clamp(min=1e-6)
