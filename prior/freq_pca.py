"""The ``freq-pca`` prior: a linear strand prior over the frequency code.

In the spirit of Perm's frequency-domain PCA basis: every strand's frequency
code (:mod:`prior.freq_code`, in the Cartesian form ``(Re F, Im F)``, 306
values) is approximated by the mean plus ``D`` principal components; a
guide's code ``z (D,)`` is its coefficients in standard units (divided by
each component's std). The hairstyle level is a Gaussian over whole guide
maps: the flattened per-texel coefficients plus the baldness channel of a
groom, ``(T * (D + 1),)``, approximated by ``H`` principal components of the
training grooms (mirrored too); the hairstyle code ``u (H,)`` is again in
standard units, so the Gaussian prior is ``‖u‖²``.

Fitted by ``groomfit train freq-pca`` (:func:`prior.train.freq_pca.fit_freq_pca`) on the same
recipe data as the VAEs (two SVDs and the held-out evaluation: minutes on 2
cores, see the manifest); shipped as
``prior/weights/freq_pca.safetensors``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch

from prior import GroomfitError
from prior import freq_code as fc
from prior.head import GUIDE_RES, TemplateHead, template_head
from prior.protocol import GuidePrior, Guides
from prior.regularisers import code_prior, guide_code_regulariser
from prior.strand_vae import cartesian_to_code, code_to_cartesian

__all__ = ["FreqPCAPrior", "load_freq_pca"]

WEIGHTS_FILE = "freq_pca.safetensors"


class FreqPCAPrior(GuidePrior):
    """Linear prior of strands (frequency-code PCA) and guide maps (Gaussian); see the module.

    Args:
        tensors: ``strand_mean (306,)``, ``strand_basis (D, 306)``, ``strand_std (D,)``,
            ``map_mean (T*(D+1),)``, ``map_basis (H, T*(D+1))``, ``map_std (H,)``.
        head: the template head the guide texels come from.
        code_weight: weight of ``‖u‖²`` per dimension.
        latent_weight, smoothness_weight: weights of ``‖z‖²`` and of the
            neighbour smoothness of the coefficient map (standard units).
    """

    name = "freq-pca"
    strand_lr = 0.05  # coefficients are in standard units
    strand_steps_scale = 1.0

    def __init__(
        self, tensors: dict[str, torch.Tensor], head: TemplateHead | None = None, *,
        code_weight: float = 1e-3, latent_weight: float = 1e-3, smoothness_weight: float = 0.01,
    ) -> None:  # fmt: skip
        need = ("strand_mean", "strand_basis", "strand_std", "map_mean", "map_basis", "map_std")
        missing = [k for k in need if k not in tensors]
        if missing:
            raise GroomfitError(f"freq-pca weights lack {', '.join(missing)}")
        self.t = {k: tensors[k].float() for k in need}
        self.head = head or template_head()
        scalp = self.head.scalp(GUIDE_RES)
        self.texels = torch.from_numpy(np.argwhere(scalp.mask))
        self.roots = torch.from_numpy(scalp.positions[scalp.mask])
        d, t = self.strand_size, len(self.texels)
        if self.t["map_mean"].shape != (t * (d + 1),):
            raise GroomfitError(
                f"freq-pca weights: the map has {self.t['map_mean'].shape[0]} values, "
                f"this head's {t} texels x {d + 1} need {t * (d + 1)}"
            )
        self.code_weight, self.latent_weight = code_weight, latent_weight
        self.smoothness_weight = smoothness_weight
        digest = hashlib.sha256()
        for k in need:
            digest.update(self.t[k].numpy().tobytes())
        self._fingerprint = f"freq-pca-{digest.hexdigest()[:12]}"

    @property
    def hairstyle_size(self) -> int:
        return int(self.t["map_basis"].shape[0])

    @property
    def strand_size(self) -> int:
        return int(self.t["strand_basis"].shape[0])

    def to(self, device) -> FreqPCAPrior:
        self.t = {k: v.to(device) for k, v in self.t.items()}
        self.texels, self.roots = self.texels.to(device), self.roots.to(device)
        return self

    def fingerprint(self) -> str:
        return self._fingerprint

    # --- strands: coefficients <-> frequency codes

    def encode_strands(self, strands: torch.Tensor) -> torch.Tensor:
        """Strands ``(..., 100, 3)`` -> coefficients ``(..., D)`` (standard units)."""
        rel = strands - strands[..., :1, :]
        x = code_to_cartesian(fc.encode(rel)) - self.t["strand_mean"]
        return (x @ self.t["strand_basis"].T) / self.t["strand_std"]

    def decode_strands(self, z: torch.Tensor) -> torch.Tensor:
        """Coefficients ``(B, T, D)`` -> strands ``(B, T, 100, 3)`` on the guide roots."""
        if z.shape[-1] != self.strand_size:
            raise ValueError(f"z must be (..., {self.strand_size}), got {tuple(z.shape)}")
        x = (z * self.t["strand_std"]) @ self.t["strand_basis"] + self.t["strand_mean"]
        roots = self.roots.to(z.dtype).expand(*z.shape[:-1], 3)
        return fc.decode(cartesian_to_code(x), roots)

    def strand_regulariser(self, z: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        return guide_code_regulariser(
            z, present, self.texels, self.latent_weight, self.smoothness_weight
        )

    # --- hairstyle: the Gaussian over guide maps

    def _flat(self, z: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        """``(B, T, D)``, ``(B, T)`` -> ``(B, T*(D+1))``: coefficients (0 where bald) + baldness."""
        z = z * present[..., None]
        return torch.cat([z, (~present).to(z.dtype)[..., None]], -1).flatten(1)

    def hairstyle_candidates(self, seed: int, count: int) -> torch.Tensor:
        g = torch.Generator().manual_seed(int(seed))
        return torch.randn(count, self.hairstyle_size, generator=g).to(self.roots.device)

    def encode_guides(self, strands: torch.Tensor, present: torch.Tensor,
                      refine: int = 0) -> torch.Tensor:  # fmt: skip
        # refine: nothing to refine, the projection onto the basis is the nearest code
        if strands.ndim != 4 or strands.shape[1] != len(self.texels):
            raise ValueError(f"strands must be (B, {len(self.texels)}, 100, 3)")
        z = self.encode_strands(strands)
        v = self._flat(z, present.bool()) - self.t["map_mean"]
        return (v @ self.t["map_basis"].T) / self.t["map_std"]

    def decode_hairstyle(self, u: torch.Tensor) -> Guides:
        if u.ndim == 1:
            u = u[None]
        v = (u * self.t["map_std"]) @ self.t["map_basis"] + self.t["map_mean"]
        v = v.reshape(len(u), len(self.texels), self.strand_size + 1)
        z, bald_t = v[..., :-1], v[..., -1].clamp(0.0, 1.0)
        bald = torch.ones(len(u), *GUIDE_RES, device=u.device, dtype=u.dtype)
        bald[:, self.texels[:, 0], self.texels[:, 1]] = bald_t
        return Guides(self.decode_strands(z), bald_t <= 0.5, bald, z)

    def hairstyle_regulariser(self, u: torch.Tensor) -> torch.Tensor:
        return self.code_weight * code_prior(u)

    def initial_strands(self) -> torch.Tensor:
        u = torch.zeros(1, self.hairstyle_size, device=self.roots.device)
        return self.decode_hairstyle(u).latents[0]


def load_freq_pca(path: str | Path | None = None, **options) -> FreqPCAPrior:
    """The shipped ``prior/weights/freq_pca.safetensors`` (or ``path``)."""
    from safetensors.torch import load_file

    from prior.weights import WEIGHTS_DIR, read_metadata

    path = Path(path) if path else WEIGHTS_DIR / WEIGHTS_FILE
    if not path.exists():
        raise GroomfitError(f"{path}: missing; fit it with `groomfit train freq-pca` (see README)")
    meta = read_metadata(path)
    if meta.get("network") != "freq-pca":
        raise GroomfitError(f"{path}: holds a {meta.get('network')!r}, not a 'freq-pca'")
    return FreqPCAPrior(load_file(str(path)), **options)
