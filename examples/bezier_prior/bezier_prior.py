"""An example third-party groomfit prior: each guide strand is one cubic Bezier curve.

A guide's code is its three free control points relative to its root,
``z (T, 9)`` metres (the root is the fixed first control point), so a strand
can bend once or twice but never curl: a deliberately small, readable model
that shows everything the reconstruction needs (:class:`prior.protocol.Prior`).
It has no hairstyle code, so ``groomfit reconstruct --prior bezier`` skips
stage 2 and fits the control points from straight strands; the prior term is
the smoothness of neighbouring guides' control points on the 24 x 32 scalp map.
:class:`prior.protocol.GuidePrior` supplies densification, the codes file and
the refusing hairstyle members; the rest is below.

Registered through the ``groomfit.priors`` entry point (``pyproject.toml`` next
to this file); ``load(**options)`` is the factory groomfit calls.
"""

from __future__ import annotations

import numpy as np
import torch

from prior.head import GUIDE_RES, template_head
from prior.protocol import GuidePrior, latent_map
from prior.regularisers import latent_smoothness

__all__ = ["BezierPrior", "load"]


class BezierPrior(GuidePrior):
    """Cubic Bezier guides (module docstring).

    Args:
        smoothness_weight: weight of the neighbour smoothness of the control
            points (cm², on the scalp map).
        length: the starting straight strands' length, metres.
    """

    name = "bezier"
    hairstyle_size = 0
    strand_size = 9
    strand_lr = 0.003  # metres per Adam step
    strand_steps_scale = 2.0

    def __init__(self, smoothness_weight: float = 0.02, length: float = 0.12) -> None:
        self.head = template_head()
        scalp = self.head.scalp(GUIDE_RES)
        self.texels = torch.from_numpy(np.argwhere(scalp.mask))
        self.roots = torch.from_numpy(scalp.positions[scalp.mask]).float()
        self.normals = torch.from_numpy(scalp.normals[scalp.mask]).float()
        self.smoothness_weight, self.length = smoothness_weight, length
        t = torch.linspace(0.0, 1.0, 100)
        # Bernstein weights of control points 1..3 (point 0, the root, adds itself)
        self.basis = torch.stack([3 * t * (1 - t) ** 2, 3 * t**2 * (1 - t), t**3], 1)  # (100, 3)

    def to(self, device) -> BezierPrior:
        for k in ("texels", "roots", "normals", "basis"):
            setattr(self, k, getattr(self, k).to(device))
        return self

    def fingerprint(self) -> str:
        return f"bezier-{self.length}"

    def initial_strands(self) -> torch.Tensor:
        """``(T, 9)``: straight strands of ``length`` along the scalp normals."""
        steps = torch.tensor([1 / 3, 2 / 3, 1.0], device=self.normals.device) * self.length
        return (steps[None, :, None] * self.normals[:, None]).reshape(-1, 9)

    def decode_strands(self, z: torch.Tensor) -> torch.Tensor:
        """``(B, T, 9)`` control points -> strands ``(B, T, 100, 3)``."""
        if z.shape[-1] != 9:
            raise ValueError(f"z must be (..., 9), got {tuple(z.shape)}")
        ctrl = z.reshape(*z.shape[:-1], 3, 3)  # (..., 3 control points, xyz)
        curve = torch.einsum("pk,...kc->...pc", self.basis.to(z.dtype), ctrl)
        return self.roots.to(z.dtype)[..., None, :] + curve

    def strand_regulariser(self, z: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        valid = torch.zeros(*GUIDE_RES, dtype=torch.bool, device=z.device)
        valid[self.texels[:, 0], self.texels[:, 1]] = present
        lmap = latent_map(z[None] * 100.0, self.texels)  # cm
        return self.smoothness_weight * latent_smoothness(lmap, valid)


def load(**options) -> BezierPrior:
    """The entry point's factory."""
    return BezierPrior(**options)
