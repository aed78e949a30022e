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


def test_the_bank_joins_the_hairstyle_candidates_only_when_asked(monkeypatch):
    """stage 2's starting codes: the prior's samples, the mean, then the bank (the
    command tests fit with --no-bank, so this is what checks the wiring)."""
    import recon.hairstyle_bank as hb
    from prior.model import GroomPrior
    from recon.config import preset_config
    from recon.stages import hairstyle_candidates

    prior = GroomPrior.load()
    bank = hairstyle_bank(prior, seeds_per_category=1)  # cached by the test above
    monkeypatch.setattr(hb, "hairstyle_bank", lambda p, progress=False: bank)
    with torch.no_grad():
        codes = hairstyle_candidates(prior, preset_config(candidates=2))
        samples = prior.hairstyle_candidates(0, 2)
    assert codes.shape == (3 + len(bank), prior.hairstyle_size)
    assert torch.equal(codes[:2], samples) and not codes[2].any()
    assert torch.equal(codes[3:], bank)
    plain = hairstyle_candidates(prior, preset_config(candidates=2, bank=False))
    assert torch.equal(plain, codes[:3])
