"""The ``none`` prior: raw guide points with smoothness only.

Each guide's code is its 100 points, ``(T, 300)`` metres (roots included and
free, as in a plain point optimisation); there is no hairstyle code, so the
reconstruction starts from straight strands along the scalp normals and
skips stage 2. The only prior term is bending + stretching
(:func:`prior.regularisers.point_regulariser`). It is the benchmark's
"prior-free" baseline (``groomfit bench`` method ``points``).
"""

from __future__ import annotations

import numpy as np
import torch

from prior.head import GUIDE_RES, TemplateHead, template_head
from prior.protocol import GuidePrior
from prior.regularisers import point_regulariser

__all__ = ["PointsPrior"]


class PointsPrior(GuidePrior):
    """Raw guide points (module docstring).

    Args:
        head: the template head (default: the shared one).
        smoothness_weight: weight of the bending + stretching term (per m²).
        length: the starting straight strands' length, metres.
    """

    name = "none"
    hairstyle_size = 0
    strand_size = 300
    strand_lr = 0.002  # metres per Adam step
    strand_steps_scale = 3.125  # 250 steps at the fast preset's 80: points need more

    def __init__(
        self, head: TemplateHead | None = None, *, smoothness_weight: float = 1e3,
        length: float = 0.12,
    ) -> None:  # fmt: skip
        self.head = head or template_head()
        scalp = self.head.scalp(GUIDE_RES)
        self.texels = torch.from_numpy(np.argwhere(scalp.mask))
        self.roots = torch.from_numpy(scalp.positions[scalp.mask])
        self.normals = torch.from_numpy(scalp.normals[scalp.mask])
        self.smoothness_weight, self.length = smoothness_weight, length

    def to(self, device) -> PointsPrior:
        self.texels, self.roots = self.texels.to(device), self.roots.to(device)
        self.normals = self.normals.to(device)
        return self

    def fingerprint(self) -> str:
        return f"none-{self.length}"

    def initial_strands(self) -> torch.Tensor:
        """``(T, 300)``: straight strands of ``length`` along the scalp normals."""
        n = self.normals.float()
        t = torch.linspace(0, self.length, 100).to(n.device)
        pts = self.roots.float()[:, None] + t[None, :, None] * n[:, None]
        return pts.reshape(len(pts), 300)

    def decode_strands(self, z: torch.Tensor) -> torch.Tensor:
        if z.shape[-1] != 300:
            raise ValueError(f"z must be (..., 300), got {tuple(z.shape)}")
        return z.reshape(*z.shape[:-1], 100, 3)

    def strand_regulariser(self, z: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        return self.smoothness_weight * point_regulariser(self.decode_strands(z))
