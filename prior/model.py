"""GroomPrior: the shipped generative hair model behind one object.

    prior = GroomPrior.load()                 # prior/weights/*.safetensors
    h = prior.sample(seed=3)                  # (1, 512) hairstyle code
    guides = prior.decode(h)                  # Guides: strands (1, T, 100, 3), baldness
    h2 = prior.encode(guides.strands, guides.present)  # refine=200: closer, slower
    mid = prior.interpolate(h, h2, 0.5)
    mix = prior.arithmetic(h1, h2, h3)        # h1 - h2 + h3

Guide strands live on the T scalp texels of the 24 x 32 map of the template
head (:mod:`prior.head`), in row-major texel order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from prior import GroomfitError
from prior.hairstyle_vae import MAP_SIZE, HairstyleVAE
from prior.head import GUIDE_RES, TemplateHead, template_head
from prior.protocol import GuidePrior, Guides
from prior.regularisers import code_prior, guide_code_regulariser
from prior.strand_vae import StrandVAE
from prior.weights import WEIGHTS_DIR, load_hairstyle_vae, load_strand_vae


class GroomPrior(GuidePrior):
    """Strand-VAE + hairstyle-VAE on the template head; the ``groomgen`` prior
    (and, with the spatial weights, ``spatial-vae``) of :mod:`prior.protocol`.

    Args:
        strand_vae, hairstyle_vae: the trained networks.
        head: the template head (default: the shared one).
        name: the registry name.
        code_weight: weight of ``‖u‖²`` (per dimension) in :meth:`hairstyle_regulariser`.
        latent_weight, smoothness_weight: weights of ``‖z‖²`` and of the
            neighbour smoothness of the latent-map in :meth:`strand_regulariser`.
    """

    bald_threshold = 0.8
    strand_lr = 0.01  # strand latents have a std of ~0.16
    strand_steps_scale = 1.0
    # encode(refine=N): the terms beside the guide error (mm). The baldness
    # cross-entropy is a mean over the texels: p = 0.5 on every texel costs
    # ~7 mm; a code of twice the training codes' norm costs 1 mm.
    refine_bald_weight = 10.0
    refine_code_weight = 0.25  # mm per unit of code_prior (||u||^2 / 512)
    refine_lr = 0.05  # Adam, in standard units of the code

    def __init__(
        self,
        strand_vae: StrandVAE,
        hairstyle_vae: HairstyleVAE,
        head: TemplateHead | None = None,
        *,
        name: str = "groomgen",
        code_weight: float = 1e-3,
        latent_weight: float = 1e-3,
        smoothness_weight: float = 0.3,
    ):
        self.strand_vae = strand_vae.eval()
        self.hairstyle_vae = hairstyle_vae.eval()
        for p in list(self.strand_vae.parameters()) + list(self.hairstyle_vae.parameters()):
            p.requires_grad_(False)
        self.head = head or template_head()
        scalp = self.head.scalp(GUIDE_RES)
        self.texels = torch.from_numpy(np.argwhere(scalp.mask))
        self.roots = torch.from_numpy(scalp.positions[scalp.mask])
        self.scalp = torch.from_numpy(scalp.mask.astype(np.float32))
        self.name = name
        self.code_weight, self.latent_weight = code_weight, latent_weight
        self.smoothness_weight = smoothness_weight
        self._fingerprint = None

    @classmethod
    def load(cls, folder: str | Path | None = None, **options) -> GroomPrior:
        """Load the shipped weights (or those in ``folder``); ``options`` go to the constructor."""
        folder = Path(folder) if folder else WEIGHTS_DIR
        sv, hv = folder / "strand_vae.safetensors", folder / "hairstyle_vae.safetensors"
        for p in (sv, hv):
            if not p.exists():
                raise GroomfitError(f"{p}: missing; train it with `groomfit train` (see README)")
        prior = cls(load_strand_vae(sv), load_hairstyle_vae(hv), **options)
        import hashlib

        digest = hashlib.sha256(sv.read_bytes() + hv.read_bytes()).hexdigest()[:12]
        prior._fingerprint = f"{prior.name}-{digest}"
        return prior

    @property
    def latent_size(self) -> int:
        return self.hairstyle_vae.cfg.latent

    @property
    def hairstyle_size(self) -> int:
        return self.hairstyle_vae.cfg.latent

    @property
    def strand_size(self) -> int:
        return self.strand_vae.cfg.latent

    def fingerprint(self) -> str:
        if self._fingerprint is None:  # built from networks in memory
            import hashlib

            digest = hashlib.sha256()
            for net in (self.strand_vae, self.hairstyle_vae):
                for v in net.state_dict().values():
                    digest.update(v.detach().cpu().numpy().tobytes())
            self._fingerprint = f"{self.name}-{digest.hexdigest()[:12]}"
        return self._fingerprint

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
        return self.strand_vae.encode_strands(strands - strands[..., :1, :])[0]

    def encode(self, strands: torch.Tensor, present: torch.Tensor | None = None,
               refine: int = 0) -> torch.Tensor:  # fmt: skip
        """Guide strands ``(B, T, 100, 3)`` (``present (B, T)``: False = bald) -> codes ``(B, 512)``.

        The encoder's code (amortised inference), then, with ``refine`` > 0,
        that many steps of :meth:`refine_code`: the encoder generalises only
        near its training grooms (a real groom's code lands far out and
        decodes to a short cap, docs/prior.md), the decoder spans more.
        """
        if strands.ndim != 4 or strands.shape[1] != len(self.texels):
            raise ValueError(
                f"strands must be (B, {len(self.texels)}, 100, 3), got {tuple(strands.shape)}"
            )
        if isinstance(refine, bool) or not isinstance(refine, int) or refine < 0:
            raise ValueError(f"refine must be an integer >= 0, not {refine!r}")
        b = len(strands)
        present = (
            torch.ones(strands.shape[:2], dtype=torch.bool) if present is None else present.bool()
        )
        lat = self.encode_strands(strands) * present[..., None]
        maps = torch.zeros(b, lat.shape[-1], *MAP_SIZE, device=lat.device)
        maps[:, :, self.texels[:, 0], self.texels[:, 1]] = lat.transpose(1, 2)
        bald = torch.zeros(b, 1, *MAP_SIZE, device=lat.device)
        bald[:, 0, self.texels[:, 0], self.texels[:, 1]] = (~present).float()
        h = self.hairstyle_vae.encode(maps, bald, self.scalp)[0]
        return self.refine_code(h, strands, present, refine) if refine else h

    def guide_error_mm(self, h: torch.Tensor, strands: torch.Tensor,
                       present: torch.Tensor) -> torch.Tensor:  # fmt: skip
        """``(B,)`` mean distance (mm) between the guides codes ``h (B, 512)``
        decode to and ``strands (B, T, 100, 3)``, over the points of the texels
        ``present (B, T)`` marks (the round-trip error of ``groomfit eval prior``)."""
        return _position_error_mm(self.decode(h).strands, strands, present)

    def refine_code(self, h: torch.Tensor, strands: torch.Tensor, present: torch.Tensor,
                    steps: int) -> torch.Tensor:  # fmt: skip
        """Codes ``h (B, 512)`` moved by ``steps`` of Adam towards the guides
        ``strands (B, T, 100, 3)`` / ``present (B, T)``: the MAP code under
        :meth:`guide_error_mm`, plus the baldness cross-entropy at every texel
        (``refine_bald_weight``) and the code's prior (``refine_code_weight``
        times :func:`prior.regularisers.code_prior`). Returns, per groom, the
        best code seen, so never a worse one than ``h`` (``(B, 512)``)."""
        present = present.bool()
        target = (~present).to(h.dtype)
        rows, cols = self.texels[:, 0], self.texels[:, 1]

        def losses(u: torch.Tensor) -> torch.Tensor:
            g = self.decode(self._h(u))
            pos = _position_error_mm(g.strands, strands, present)
            bald = g.baldness[:, rows, cols].clamp(1e-4, 1 - 1e-4)
            bce = torch.nn.functional.binary_cross_entropy(bald, target, reduction="none").mean(1)
            prior = u.square().mean(1)  # code_prior per groom
            return pos + self.refine_bald_weight * bce + self.refine_code_weight * prior

        with torch.enable_grad():
            u = self._u(h.detach()).clone().requires_grad_(True)
            best_u = u.detach().clone()
            best = torch.full((len(h),), float("inf"), dtype=h.dtype, device=h.device)
            opt = torch.optim.Adam([u], lr=self.refine_lr)
            for step in range(steps + 1):
                loss = losses(u)
                better = loss.detach() < best
                best = torch.where(better, loss.detach(), best)
                best_u[better] = u.detach()[better]
                if step == steps:
                    break
                (grad,) = torch.autograd.grad(loss.sum(), [u])
                u.grad = grad
                opt.step()
        return self._h(best_u)

    # --- the Prior protocol (prior.protocol): u = (h - code_mean) / code_std

    def _h(self, u: torch.Tensor) -> torch.Tensor:
        hv = self.hairstyle_vae
        return hv.code_mean + hv.code_std * u

    def _u(self, h: torch.Tensor) -> torch.Tensor:
        hv = self.hairstyle_vae
        return (h - hv.code_mean) / hv.code_std

    def hairstyle_candidates(self, seed: int, count: int) -> torch.Tensor:
        """``(count, 512)`` codes of :meth:`sample` in standard units."""
        return self._u(self.sample(seed, count))

    def encode_guides(self, strands: torch.Tensor, present: torch.Tensor,
                      refine: int = 0) -> torch.Tensor:  # fmt: skip
        return self._u(self.encode(strands, present, refine=refine))

    def decode_hairstyle(self, u: torch.Tensor) -> Guides:
        return self.decode(self._h(u))

    def hairstyle_regulariser(self, u: torch.Tensor) -> torch.Tensor:
        return self.code_weight * code_prior(u)

    def initial_strands(self) -> torch.Tensor:
        """The mean hairstyle's latents ``(T, 64)``."""
        return self.decode(self.hairstyle_vae.code_mean[None]).latents[0]

    def decode_strands(self, z: torch.Tensor) -> torch.Tensor:
        return self.decode_latents(z)

    def strand_regulariser(self, z: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        return guide_code_regulariser(
            z, present, self.texels, self.latent_weight, self.smoothness_weight
        )

    code_for_file, code_from_file = _h, _u  # codes files hold h itself

    @staticmethod
    def interpolate(h1: torch.Tensor, h2: torch.Tensor, t: float | torch.Tensor) -> torch.Tensor:
        """Linear interpolation of hairstyle codes (t = 0 gives h1)."""
        return h1 + (h2 - h1) * t

    @staticmethod
    def arithmetic(h1: torch.Tensor, h2: torch.Tensor, h3: torch.Tensor) -> torch.Tensor:
        """``h1 - h2 + h3``: apply the difference between h1 and h2 to h3."""
        return h1 - h2 + h3


CODES_KEYS = {"h": (1, 512), "latent_map": (1, 64, 24, 32), "baldness": (1, 1, 24, 32)}
"""The codes of the ``groomgen`` prior; other priors differ in ``h``'s and the
latent-map's channel counts (``(1, H)``, ``(1, D, 24, 32)``)."""


def _position_error_mm(decoded: torch.Tensor, strands: torch.Tensor,
                       present: torch.Tensor) -> torch.Tensor:  # fmt: skip
    """``(B,)`` mean point distance (mm) between ``decoded`` and ``strands``
    ``(B, T, 100, 3)`` over the texels ``present (B, T)`` marks."""
    err = (decoded - strands).norm(dim=-1).mean(-1) * 1000  # (B, T)
    on = present.to(err.dtype)
    return (err * on).sum(1) / on.sum(1).clamp(min=1)


def _check_code_shape(k: str, shape: tuple) -> bool:
    if k == "h":
        return len(shape) == 2 and shape[0] == 1
    if k == "latent_map":
        return len(shape) == 4 and shape[0] == 1 and shape[2:] == MAP_SIZE
    if k == "baldness":
        return shape == (1, 1, *MAP_SIZE)
    return False


def save_codes(path: str | Path, codes: dict[str, torch.Tensor], **meta) -> None:
    """Write fitted codes (``h (1, H)``, ``latent_map (1, D, 24, 32)``,
    ``baldness (1, 1, 24, 32)`` with 1 = bald; any subset) as safetensors, with
    ``meta`` (JSON-able; ``prior`` names the prior that decodes them) in the metadata."""
    import json

    from safetensors.torch import save_file

    for k, v in codes.items():
        if not _check_code_shape(k, tuple(v.shape)):
            raise ValueError(f"codes[{k!r}] must be one of {CODES_KEYS} (any H, D) with its shape")
    save_file(
        {k: v.detach().cpu().float().contiguous() for k, v in codes.items()},
        str(path),
        metadata={"groomfit": json.dumps({"kind": "codes", **meta})},
    )


def read_codes(path: str | Path) -> tuple[dict[str, torch.Tensor], dict]:
    """``(codes, meta)`` of a codes file written by :func:`save_codes`
    (``groomfit reconstruct``'s ``codes.safetensors``); ``meta["prior"]`` is the
    prior's name (``groomgen`` for files that predate it). Raises
    :class:`GroomfitError` for anything else."""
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
    meta.setdefault("prior", "groomgen")
    for k, v in codes.items():
        if k in CODES_KEYS and not _check_code_shape(k, tuple(v.shape)):
            raise GroomfitError(f"{path}: {k} has shape {tuple(v.shape)}")
        if meta["prior"] == "groomgen" and k in CODES_KEYS and tuple(v.shape) != CODES_KEYS[k]:
            raise GroomfitError(f"{path}: {k} has shape {tuple(v.shape)}, expected {CODES_KEYS[k]}")
    return codes, meta


def load_codes(path: str | Path) -> dict[str, torch.Tensor]:
    """The tensors of :func:`read_codes`."""
    return read_codes(path)[0]
