"""Shared by the densify and guide-grid tests: the dense texels' guide
neighbours, the guide roots, and a wavy strand shape."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prior.guide_grid import neighbours
from prior.head import DENSE_RES, GUIDE_RES


@pytest.fixture(scope="session")
def nb(head):
    """The dense texels' four guide neighbours on the template scalp."""
    return neighbours(DENSE_RES, head)


@pytest.fixture(scope="session")
def guide_roots(head):
    """``(positions (T, 3), normals (T, 3), texels (T, 2) as (row, col))`` of the guide texels."""
    scalp = head.scalp(GUIDE_RES)
    return (
        torch.from_numpy(scalp.positions[scalp.mask]),
        torch.from_numpy(scalp.normals[scalp.mask]),
        np.argwhere(scalp.mask),
    )


def wavy(n_points: int = 100, length: float = 0.12, phase: float = 0.0) -> torch.Tensor:
    """A ``(100, 3)`` root-relative wavy strand hanging down and back."""
    s = torch.linspace(0, 1, n_points)
    return torch.stack(
        [0.01 * torch.sin(12 * s + phase), -length * s, -0.04 * s + 0.005 * torch.cos(9 * s)], -1
    ) - torch.tensor([0.0, 0.0, 0.005])


def wavy_at_root(shape: torch.Tensor) -> torch.Tensor:
    """``shape`` moved so that its first point is at the origin."""
    return shape - shape[:1]
