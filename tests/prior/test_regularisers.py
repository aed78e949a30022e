"""prior.regularisers: values against hand computations, gradcheck in float64."""

from __future__ import annotations

import pytest
import torch

from prior.regularisers import code_prior, latent_prior, latent_smoothness, point_regulariser


def test_code_and_latent_priors():
    assert float(code_prior(torch.ones(2, 8))) == 1.0
    assert float(latent_prior(torch.full((3, 4), 2.0))) == 4.0


def test_latent_smoothness_counts_only_valid_neighbours():
    valid = torch.zeros(4, 5, dtype=torch.bool)
    valid[1:3, 1:4] = True
    flat = torch.ones(1, 3, 4, 5)
    assert float(latent_smoothness(flat, valid)) == 0.0
    bumpy = flat.clone()
    bumpy[0, :, 0, 0] = 100.0  # outside the valid texels: ignored
    assert float(latent_smoothness(bumpy, valid)) == 0.0
    bumpy[0, :, 1, 1] = 3.0  # inside: two of the 7 valid neighbour pairs differ by 2
    assert float(latent_smoothness(bumpy, valid)) == pytest.approx(2 * 4.0 / 7)
    m = torch.rand(1, 2, 4, 5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda m: latent_smoothness(m, valid), (m,))
    with pytest.raises(ValueError):
        latent_smoothness(torch.zeros(3, 4, 5), valid)


def test_point_regulariser_is_zero_for_straight_even_strands():
    t = torch.linspace(0, 0.1, 20, dtype=torch.float64)
    straight = torch.stack([t, 2 * t, 0 * t], -1)[None].repeat(3, 1, 1)
    assert float(point_regulariser(straight)) == pytest.approx(0.0, abs=1e-20)
    bent = straight.clone()
    bent[:, 10, 2] += 0.01  # one kink: bending 0.01² at three second differences
    assert float(point_regulariser(bent)) > 1e-6
    p = torch.rand(2, 6, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(point_regulariser, (p,))
    with pytest.raises(ValueError):
        point_regulariser(torch.zeros(5, 3))
