"""recon.hairstyle_bank: one code per recipe category, cached on disk."""

import torch

from recon.hairstyle_bank import hairstyle_bank


def test_hairstyle_bank_is_cached():
    from prior.model import GroomPrior
    from prior.synth import RECIPES

    prior = GroomPrior.load()
    bank = hairstyle_bank(prior, seeds_per_category=1)
    assert bank.shape == (len(RECIPES), 512) and torch.isfinite(bank).all()
    from prior.head import cache_dir

    assert list(cache_dir().glob("hairstyle_bank_groomgen_1_*.npy"))
    assert torch.equal(hairstyle_bank(prior, seeds_per_category=1), bank)
