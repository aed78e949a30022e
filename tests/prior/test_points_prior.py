"""prior.points_prior: the prior-free ``none`` prior decodes raw, evenly spaced points."""

import pytest
import torch

from prior.registry import load_prior


def test_points_prior_is_raw_points():
    prior = load_prior("none")
    z = prior.initial_strands()
    s = prior.decode_strands(z[None])[0]
    seg = (s[:, 1:] - s[:, :-1]).norm(dim=-1)
    torch.testing.assert_close(seg, torch.full_like(seg, 0.12 / 99), atol=1e-6, rtol=0)
    assert float(prior.strand_regulariser(z, torch.ones(len(z), dtype=torch.bool))) < 1e-10
    with pytest.raises(ValueError):
        prior.decode_strands(torch.zeros(1, 5, 9))
