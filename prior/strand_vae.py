"""Strand-VAE (paper Sec. 3.1): a strand's 459-value frequency code <-> a 64-d latent.

``representation="spatial"`` is the paper's ablation (Sec. 4.3, Table 5): the
same networks on the strand's root-relative points (297 values) instead of the
frequency code; it is the ``spatial-vae`` prior of ``groomfit reconstruct --prior``.

Encoder: a 7-layer MLP (input layer, 5 residual hidden layers with batch
norm, output layer giving mean and log-variance). Decoder, 6 layers: the
paper's modulated sine network (Mehta et al. 2021; a ReLU modulator MLP
whose outputs multiply the sine activations of a synthesis MLP) is
implemented as ``decoder="modulated-sine"``, but the shipped model uses a
residual SiLU MLP of the same depth (``decoder="mlp"``): in a 400-step
ablation on the synthetic data the sine decoder stayed at the mean strand
(85 mm) while the MLP reached 10 mm (docs/prior.md,
``benchmarks/ablation_strand_decoder.py``).

Deviations from the paper, each switchable in :class:`StrandVAEConfig`:

* the network's input and output layers see the code in Cartesian form,
  ``(Re F, Im F) = |F| (cos, sin)`` (306 values), standardised per dimension
  (mean/std of the training data, stored as buffers). The 459-value code and
  this form hold the same information, but the Cartesian one has no sign
  flips where an amplitude passes through zero (the DC bands' phase is
  +-1), which a plain regression of (|F|, cos, sin) cannot follow;
* an auxiliary L1 loss on the decoded strand positions (mm) is added to the
  paper's amplitude / amplitude-weighted-phase / KL loss (Eq. 1-3), because
  the positional error is what the metric and the reconstruction care about;
* so is the error of the decoded segment vectors (mm, the paper's local
  error, weight 3): without it the curls of long ringlets came out as
  smooth spirals (local error 3.6 mm on long_curly). In 2,500-step pilots
  it lowered the held-out local error from 0.57 to 0.26 mm (weight 1) and
  the positional error with it (docs/prior.md).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from prior import freq_code as fc


@dataclass
class StrandVAEConfig:
    latent: int = 64  # D_s
    hidden: int = 256  # paper: 1024; 256 keeps CPU training and decoding fast
    encoder_layers: int = 7  # linear layers, input and output included
    decoder_layers: int = 6  # linear layers of the decoder, output included
    decoder: str = (
        "mlp"  # "mlp" (shipped) or "modulated-sine" (the paper's; trains worse here, see docs)
    )
    omega: float = (
        1.0  # SIREN frequency of the first synthesis layer (30 in SIREN; 1 trains far better here)
    )
    kl_weight: float = 1e-4  # lambda_KL^s (paper Eq. 1)
    position_weight: float = 0.02  # weight of the decoded-position L1 (mm); 0 = paper loss
    net_weight: float = 1.0  # weight of the L1 in the standardised network space; 0 = paper loss
    local_weight: float = 3.0  # weight of the segment-vector error (mm); 0 = off; frequency only
    amplitude_scale: float = 1000.0  # amplitudes enter the losses in mm
    cartesian: bool = True  # network in/out as (Re, Im); False: the raw 459 code (paper)
    representation: str = "frequency"  # or "spatial": root-relative points (paper's ablation)

    def to_dict(self) -> dict:
        return asdict(self)


class _ResidualBlock(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.linear = nn.Linear(width, width)
        self.norm = nn.BatchNorm1d(width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + torch.nn.functional.silu(self.norm(self.linear(x)))


SPATIAL_SIZE = 99 * 3  # points 1..99 of a root-relative strand (point 0 is the root)


def code_size(cfg: StrandVAEConfig) -> int:
    """Length of a strand's code: 459 (frequency) or 297 (spatial)."""
    return SPATIAL_SIZE if cfg.representation == "spatial" else fc.CODE_SIZE


def net_size(cfg: StrandVAEConfig) -> int:
    """Width of the network's input/output layer: 306 (Cartesian), 459 or 297 (spatial)."""
    if cfg.representation == "spatial":
        return SPATIAL_SIZE
    return 2 * fc.PART_SIZE if cfg.cartesian else fc.CODE_SIZE


def code_to_cartesian(code: torch.Tensor) -> torch.Tensor:
    """``(..., 459)`` -> ``(..., 306)``: real parts then imaginary parts."""
    amp = code[..., fc.AMPLITUDE]
    return torch.cat([amp * code[..., fc.COS], amp * code[..., fc.SIN]], dim=-1)


def cartesian_to_code(x: torch.Tensor) -> torch.Tensor:
    """``(..., 306)`` -> ``(..., 459)`` (phase (1, 0) where the amplitude is 0)."""
    re, im = x[..., : fc.PART_SIZE], x[..., fc.PART_SIZE :]
    amp = torch.sqrt(re * re + im * im + 1e-18)
    return torch.cat([amp, re / amp, im / amp], dim=-1)


class StrandEncoder(nn.Module):
    """``(B, 306 or 459)`` standardised codes -> mean, log-variance ``(B, latent)``."""

    def __init__(self, cfg: StrandVAEConfig) -> None:
        super().__init__()
        self.inp = nn.Linear(net_size(cfg), cfg.hidden)
        self.blocks = nn.Sequential(
            *[_ResidualBlock(cfg.hidden) for _ in range(cfg.encoder_layers - 2)]
        )
        self.out = nn.Linear(cfg.hidden, 2 * cfg.latent)
        # Start with a small posterior variance: with unit noise the decoder
        # first sees almost pure noise and learns only the mean strand.
        with torch.no_grad():
            self.out.bias[cfg.latent :].fill_(-6.0)

    def forward(self, x: torch.Tensor):
        h = self.blocks(torch.nn.functional.silu(self.inp(x)))
        mu, logvar = self.out(h).chunk(2, dim=-1)
        return mu, logvar.clamp(-20.0, 10.0)


class _SineLayer(nn.Module):
    def __init__(self, fan_in: int, fan_out: int, omega: float, first: bool) -> None:
        super().__init__()
        self.linear = nn.Linear(fan_in, fan_out)
        self.omega = omega
        bound = 1.0 / fan_in if first else math.sqrt(6.0 / fan_in) / omega
        nn.init.uniform_(self.linear.weight, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sin(self.omega * self.linear(x))


class StrandDecoder(nn.Module):
    """Modulated sine network: latent ``(B, latent)`` -> standardised code ``(B, 306 or 459)``.

    As in Mehta et al. (2021), the latent drives only the modulator (a ReLU
    MLP whose layer outputs multiply the sine activations); the synthesis
    network's input is a learned constant, so its sines see bounded inputs
    however large the latents grow.
    """

    def __init__(self, cfg: StrandVAEConfig) -> None:
        super().__init__()
        n = cfg.decoder_layers - 1  # hidden sine layers; the last layer is linear
        self.start = nn.Parameter(torch.empty(cfg.hidden).uniform_(-1.0, 1.0))
        self.synthesis = nn.ModuleList(
            [
                _SineLayer(cfg.hidden, cfg.hidden, cfg.omega if i == 0 else 1.0, i == 0)
                for i in range(n)
            ]
        )
        self.modulator = nn.ModuleList(
            [
                nn.Linear(cfg.latent if i == 0 else cfg.hidden + cfg.latent, cfg.hidden)
                for i in range(n)
            ]
        )
        self.out = nn.Linear(cfg.hidden, net_size(cfg))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h, g = self.start.expand(len(z), -1), None
        for i, (syn, mod) in enumerate(zip(self.synthesis, self.modulator, strict=True)):
            g = torch.relu(mod(z if i == 0 else torch.cat([g, z], dim=-1)))
            h = g * syn(h)
        return self.out(h)


class _DecoderBlock(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.linear = nn.Linear(width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + torch.nn.functional.silu(self.linear(x))


class StrandMLPDecoder(nn.Module):
    """Residual SiLU MLP: latent ``(B, latent)`` -> standardised code ``(B, 306 or 459)``."""

    def __init__(self, cfg: StrandVAEConfig) -> None:
        super().__init__()
        self.inp = nn.Linear(cfg.latent, cfg.hidden)
        self.blocks = nn.Sequential(
            *[_DecoderBlock(cfg.hidden) for _ in range(cfg.decoder_layers - 2)]
        )
        self.out = nn.Linear(cfg.hidden, net_size(cfg))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.out(self.blocks(torch.nn.functional.silu(self.inp(z))))


class StrandVAE(nn.Module):
    """Strand-VAE with its code normalisation.

    ``represent(strands)`` turns root-relative strands ``(..., 100, 3)`` into
    codes: 459-value frequency codes (:mod:`prior.freq_code`) or, with
    ``representation="spatial"``, 297 point coordinates. ``encode(code) ->
    (mu, logvar)`` and ``decode(z) -> code`` work on those codes;
    ``decode_strands(z, roots)`` gives ``(..., 100, 3)`` points.
    """

    def __init__(self, cfg: StrandVAEConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or StrandVAEConfig()
        if self.cfg.representation not in ("frequency", "spatial"):
            raise ValueError(f"unknown representation {self.cfg.representation!r}")
        self.encoder = StrandEncoder(self.cfg)
        if self.cfg.decoder not in ("mlp", "modulated-sine"):
            raise ValueError(f"unknown decoder {self.cfg.decoder!r}")
        self.decoder = (
            StrandMLPDecoder(self.cfg) if self.cfg.decoder == "mlp" else StrandDecoder(self.cfg)
        )
        self.register_buffer("code_mean", torch.zeros(net_size(self.cfg)))
        self.register_buffer("code_std", torch.ones(net_size(self.cfg)))

    @property
    def spatial(self) -> bool:
        return self.cfg.representation == "spatial"

    def _to_net(self, code: torch.Tensor) -> torch.Tensor:
        return code_to_cartesian(code) if self.cfg.cartesian and not self.spatial else code

    def _from_net(self, x: torch.Tensor) -> torch.Tensor:
        return cartesian_to_code(x) if self.cfg.cartesian and not self.spatial else x

    def represent(self, strands: torch.Tensor) -> torch.Tensor:
        """Root-relative strands ``(..., 100, 3)`` metres -> codes ``(..., 459 or 297)``."""
        if strands.shape[-2:] != (100, 3):
            raise ValueError(f"strands must be (..., 100, 3), got {tuple(strands.shape)}")
        if self.spatial:
            return strands[..., 1:, :].reshape(*strands.shape[:-2], SPATIAL_SIZE)
        return fc.encode(strands)

    def strands_of(self, code: torch.Tensor, roots: torch.Tensor) -> torch.Tensor:
        """Codes ``(..., 459 or 297)`` and roots ``(..., 3)`` -> strands ``(..., 100, 3)``."""
        if self.spatial:
            rel = code.reshape(*code.shape[:-1], 99, 3)
            return torch.cat([roots[..., None, :], roots[..., None, :] + rel], dim=-2)
        return fc.decode(code, roots)

    def set_normalisation(self, codes: torch.Tensor) -> None:
        """Standardise with the mean and std of training codes ``(N, 459 or 297)``."""
        x = self._to_net(codes)
        self.code_mean.copy_(x.mean(0))
        self.code_std.copy_(x.std(0).clamp(min=1e-6))

    def encode(self, code: torch.Tensor):
        if code.shape[-1] != code_size(self.cfg):
            raise ValueError(f"code must be (..., {code_size(self.cfg)}), got {tuple(code.shape)}")
        batch = code.shape[:-1]
        x = (self._to_net(code) - self.code_mean) / self.code_std
        mu, logvar = self.encoder(x.reshape(-1, x.shape[-1]))
        return mu.reshape(*batch, -1), logvar.reshape(*batch, -1)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        if z.shape[-1] != self.cfg.latent:
            raise ValueError(f"z must be (..., {self.cfg.latent}), got {tuple(z.shape)}")
        batch = z.shape[:-1]
        out = self._from_net(
            self.decoder(z.reshape(-1, self.cfg.latent)) * self.code_std + self.code_mean
        )
        return out.reshape(*batch, code_size(self.cfg))

    def encode_strands(self, strands: torch.Tensor):
        """Root-relative strands ``(..., 100, 3)`` -> ``(mu, logvar)`` ``(..., latent)``."""
        return self.encode(self.represent(strands))

    def decode_strands(self, z: torch.Tensor, roots: torch.Tensor) -> torch.Tensor:
        """Latents ``(..., latent)`` and roots ``(..., 3)`` -> strands ``(..., 100, 3)``."""
        return self.strands_of(self.decode(z), roots)

    def forward(self, code: torch.Tensor, generator: torch.Generator | None = None):
        """Reconstruct codes ``(B, 459 or 297)``: returns ``(code_hat, mu, logvar)``."""
        mu, logvar = self.encode(code)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        z = mu + eps * torch.exp(0.5 * logvar) if self.training else mu
        return self.decode(z), mu, logvar


def strand_vae_loss(
    cfg: StrandVAEConfig,
    code_hat: torch.Tensor,
    code: torch.Tensor,
    mu: torch.Tensor,
    logvar: torch.Tensor,
    model: StrandVAE | None = None,
) -> dict[str, torch.Tensor]:
    """Paper Eq. 1-3 plus the optional position and network-space terms
    (the latter needs ``model`` for its standardisation); scalars. Spatial
    codes: the position L1 (mm, weight 1) replaces the amplitude and phase terms."""
    kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(-1)).mean()
    if cfg.representation == "spatial":
        pos = (code_hat - code).reshape(*code.shape[:-1], 99, 3).norm(dim=-1).mean() * 1000.0
        out = {"position_mm": pos, "kl": kl}
        total = pos + cfg.kl_weight * kl
        if cfg.net_weight > 0 and model is not None:
            out["net"] = ((code_hat - code) / model.code_std).abs().mean()
            total = total + cfg.net_weight * out["net"]
        out["total"] = total
        return out
    s = cfg.amplitude_scale
    amp_hat, amp = code_hat[..., fc.AMPLITUDE] * s, code[..., fc.AMPLITUDE] * s
    loss_a = (amp_hat - amp).abs().mean()
    # phase weighted by the normalised ground-truth amplitude per (segment, axis)
    w = amp.reshape(*amp.shape[:-1], fc.NUM_SEGMENTS * 3, fc.NUM_BANDS)
    w = (w / w.sum(-1, keepdim=True).clamp(min=1e-9)).reshape(amp.shape)
    phase = (code_hat[..., fc.COS] - code[..., fc.COS]).abs() + (
        code_hat[..., fc.SIN] - code[..., fc.SIN]
    ).abs()
    loss_p = (w * phase).sum(-1).mean() / (fc.NUM_SEGMENTS * 3)
    out = {"amplitude": loss_a, "phase": loss_p, "kl": kl}
    total = loss_a + loss_p + cfg.kl_weight * kl
    if cfg.position_weight > 0 or cfg.local_weight > 0:
        zero = torch.zeros(code.shape[:-1] + (3,), dtype=code.dtype, device=code.device)
        pred, gt = fc.decode(code_hat, zero), fc.decode(code, zero)
        pos = (pred - gt).norm(dim=-1).mean() * 1000.0
        out["position_mm"] = pos
        total = total + cfg.position_weight * pos
        if cfg.local_weight > 0:
            # the local metric (paper Sec. 4.2): error of the segment vectors
            out["local_mm"] = (pred.diff(dim=-2) - gt.diff(dim=-2)).norm(dim=-1).mean() * 1000.0
            total = total + cfg.local_weight * out["local_mm"]
    if cfg.net_weight > 0 and model is not None:
        to_net = model._to_net
        net = ((to_net(code_hat) - to_net(code)) / model.code_std).abs().mean()
        out["net"] = net
        total = total + cfg.net_weight * net
    out["total"] = total
    return out
