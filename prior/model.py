"""GroomPrior: the shipped generative hair model behind one object.

    prior = GroomPrior.load()                 # prior/weights/*.safetensors
    h = prior.sample(seed=3)                  # (1, 512) hairstyle code
    guides = prior.decode(h)                  # Guides: strands (1, T, 100, 3), baldness
    h2 = prior.encode(guides.strands, guides.present)
    mid = prior.interpolate(h, h2, 0.5)
    mix = prior.arithmetic(h1, h2, h3)        # h1 - h2 + h3

Guide strands live on the T scalp texels of the 24 x 32 map of the template
head (:mod:`prior.head`), in row-major texel order.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from prior import GroomfitError
from prior import freq_code as fc
from prior.hairstyle_vae import MAP_SIZE, HairstyleVAE
from prior.head import GUIDE_RES, TemplateHead, template_head
from prior.strand_vae import StrandVAE
from prior.strands import Strands
from prior.weights import WEIGHTS_DIR, load_hairstyle_vae, load_strand_vae


@dataclass
class Guides:
    """Decoded guides: ``strands (B, T, 100, 3)`` metres, ``present (B, T)`` bool
    (False where bald), ``baldness (B, 24, 32)`` probabilities, ``latents (B, T, 64)``."""

    strands: torch.Tensor
    present: torch.Tensor
    baldness: torch.Tensor
    latents: torch.Tensor

    def groom(self, i: int = 0) -> Strands:
        """Groom ``i`` as :class:`Strands` (present guides only, with root UVs)."""
        scalp = template_head().scalp(GUIDE_RES)
        uv = torch.from_numpy(scalp.uv[scalp.mask])
        keep = self.present[i]
        return Strands(self.strands[i][keep].float(), uv[keep.cpu()].to(self.strands.device))


class GroomPrior:
    """Strand-VAE + hairstyle-VAE on the template head."""

    bald_threshold = 0.8

    def __init__(
        self, strand_vae: StrandVAE, hairstyle_vae: HairstyleVAE, head: TemplateHead | None = None
    ):
        self.strand_vae = strand_vae.eval()
        self.hairstyle_vae = hairstyle_vae.eval()
        self.head = head or template_head()
        scalp = self.head.scalp(GUIDE_RES)
        self.texels = torch.from_numpy(np.argwhere(scalp.mask))
        self.roots = torch.from_numpy(scalp.positions[scalp.mask])
        self.scalp = torch.from_numpy(scalp.mask.astype(np.float32))

    @classmethod
    def load(cls, folder: str | Path | None = None) -> GroomPrior:
        """Load the shipped weights (or those in ``folder``)."""
        folder = Path(folder) if folder else WEIGHTS_DIR
        sv, hv = folder / "strand_vae.safetensors", folder / "hairstyle_vae.safetensors"
        for p in (sv, hv):
            if not p.exists():
                raise GroomfitError(f"{p}: missing; train it with `groomfit train` (see README)")
        return cls(load_strand_vae(sv), load_hairstyle_vae(hv))

    @property
    def latent_size(self) -> int:
        return self.hairstyle_vae.cfg.latent

    def to(self, device) -> GroomPrior:
        self.strand_vae.to(device)
        self.hairstyle_vae.to(device)
        self.roots, self.scalp, self.texels = (
            self.roots.to(device),
            self.scalp.to(device),
            self.texels.to(device),
        )
        return self

    def sample(self, seed: int = 0, count: int = 1) -> torch.Tensor:
        """``(count, 512)`` hairstyle codes drawn with ``seed`` from the Gaussian
        of the training grooms' codes (per-dimension mean and std)."""
        g = torch.Generator().manual_seed(int(seed))
        eps = torch.randn(count, self.latent_size, generator=g).to(self.roots.device)
        return self.hairstyle_vae.code_mean + self.hairstyle_vae.code_std * eps

    def decode_map(self, h: torch.Tensor):
        """Codes ``(B, 512)`` -> latent-map ``(B, 64, 24, 32)`` and baldness probabilities ``(B, 24, 32)``."""
        m, b = self.hairstyle_vae.decode(h)
        return m, torch.sigmoid(b[:, 0])

    def decode(self, h: torch.Tensor) -> Guides:
        """Hairstyle codes ``(B, 512)`` -> guide strands on every scalp texel."""
        if h.ndim == 1:
            h = h[None]
        m, bald = self.decode_map(h)
        lat = m[:, :, self.texels[:, 0], self.texels[:, 1]].transpose(1, 2)  # (B, T, 64)
        strands = self.strand_vae.decode_strands(lat, self.roots.expand(len(h), -1, -1))
        present = bald[:, self.texels[:, 0], self.texels[:, 1]] <= self.bald_threshold
        return Guides(strands, present, bald, lat)

    def decode_latents(self, latents: torch.Tensor) -> torch.Tensor:
        """Per-texel strand latents ``(B, T, 64)`` -> guide strands ``(B, T, 100, 3)``."""
        return self.strand_vae.decode_strands(latents, self.roots.expand(latents.shape[0], -1, -1))

    def encode_strands(self, strands: torch.Tensor) -> torch.Tensor:
        """Guide strands ``(B, T, 100, 3)`` on the scalp texels -> strand latents ``(B, T, 64)``."""
        code = fc.encode(strands - strands[..., :1, :])
        return self.strand_vae.encode(code)[0]

    def encode(self, strands: torch.Tensor, present: torch.Tensor | None = None) -> torch.Tensor:
        """Guide strands ``(B, T, 100, 3)`` (``present (B, T)``: False = bald) -> codes ``(B, 512)``."""
        if strands.ndim != 4 or strands.shape[1] != len(self.texels):
            raise ValueError(
                f"strands must be (B, {len(self.texels)}, 100, 3), got {tuple(strands.shape)}"
            )
        b = len(strands)
        present = (
            torch.ones(strands.shape[:2], dtype=torch.bool) if present is None else present.bool()
        )
        lat = self.encode_strands(strands) * present[..., None]
        maps = torch.zeros(b, lat.shape[-1], *MAP_SIZE, device=lat.device)
        maps[:, :, self.texels[:, 0], self.texels[:, 1]] = lat.transpose(1, 2)
        bald = torch.zeros(b, 1, *MAP_SIZE, device=lat.device)
        bald[:, 0, self.texels[:, 0], self.texels[:, 1]] = (~present).float()
        return self.hairstyle_vae.encode(maps, bald, self.scalp)[0]

    def decode_codes(self, codes: dict[str, torch.Tensor]) -> Guides:
        """Guides of a fitted codes file (:func:`load_codes`): the per-guide
        latent-map and baldness when present (the reconstruction's stage 3),
        else the hairstyle code ``h`` decoded."""
        if "latent_map" in codes and bool(codes["latent_map"].abs().sum() > 0):
            m = codes["latent_map"].to(self.roots.device).float()
            if "baldness" in codes:
                bald = codes["baldness"].to(self.roots.device).float()[:, 0]
            else:  # no baldness map: hair on every scalp texel
                bald = torch.zeros(m.shape[0], *MAP_SIZE, device=m.device)
            lat = m[:, :, self.texels[:, 0], self.texels[:, 1]].transpose(1, 2)
            strands = self.decode_latents(lat)
            present = bald[:, self.texels[:, 0], self.texels[:, 1]] <= 0.5
            return Guides(strands, present, bald, lat)
        if "h" not in codes:
            raise GroomfitError("the codes file has neither a latent-map nor a hairstyle code h")
        return self.decode(codes["h"].to(self.roots.device).float())

    @staticmethod
    def interpolate(h1: torch.Tensor, h2: torch.Tensor, t: float | torch.Tensor) -> torch.Tensor:
        """Linear interpolation of hairstyle codes (t = 0 gives h1)."""
        return h1 + (h2 - h1) * t

    @staticmethod
    def arithmetic(h1: torch.Tensor, h2: torch.Tensor, h3: torch.Tensor) -> torch.Tensor:
        """``h1 - h2 + h3``: apply the difference between h1 and h2 to h3."""
        return h1 - h2 + h3


CODES_KEYS = {"h": (1, 512), "latent_map": (1, 64, 24, 32), "baldness": (1, 1, 24, 32)}


def save_codes(path: str | Path, codes: dict[str, torch.Tensor], **meta) -> None:
    """Write fitted codes (``h (1, 512)``, ``latent_map (1, 64, 24, 32)``,
    ``baldness (1, 1, 24, 32)`` with 1 = bald; any subset) as safetensors, with
    ``meta`` (JSON-able) in the metadata."""
    import json

    from safetensors.torch import save_file

    for k, v in codes.items():
        if k not in CODES_KEYS or tuple(v.shape) != CODES_KEYS[k]:
            raise ValueError(f"codes[{k!r}] must be one of {CODES_KEYS} with its shape")
    save_file(
        {k: v.detach().cpu().float().contiguous() for k, v in codes.items()},
        str(path),
        metadata={"groomfit": json.dumps({"kind": "codes", **meta})},
    )


def load_codes(path: str | Path) -> dict[str, torch.Tensor]:
    """Read a codes file written by :func:`save_codes` (``groomfit reconstruct``'s
    ``codes.safetensors``); raises :class:`GroomfitError` for anything else."""
    import json

    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            meta = json.loads((f.metadata() or {}).get("groomfit", "{}"))
            codes = {k: f.get_tensor(k) for k in f.keys()}
    except FileNotFoundError:
        raise GroomfitError(f"{path}: no such file") from None
    except Exception as e:  # safetensors raises its own error types
        raise GroomfitError(f"{path}: not a safetensors file ({e})") from None
    if meta.get("kind") != "codes":
        raise GroomfitError(f"{path}: not a groomfit codes file (from `groomfit reconstruct`)")
    for k, v in codes.items():
        if k in CODES_KEYS and tuple(v.shape) != CODES_KEYS[k]:
            raise GroomfitError(f"{path}: {k} has shape {tuple(v.shape)}, expected {CODES_KEYS[k]}")
    return codes
