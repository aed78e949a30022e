"""recon.objective: the bilinear guide interpolation the image terms see equals
prior.densify's, and its gradients reach only the guides it blends."""

import torch

from recon.objective import BilinearGuides


def test_bilinear_guides_match_densify_upsample():
    from prior.densify import upsample
    from prior.model import GroomPrior

    prior = GroomPrior.load()
    with torch.no_grad():
        g = prior.decode(prior.sample(1))
    present = g.present[0].clone()
    present[::7] = False
    interp = BilinearGuides(present, (48, 64))
    ours = interp(g.strands[0])
    ref = upsample(g.strands[0], present, resolution=(48, 64), keep_clearance=False).points
    assert ours.shape == ref.shape
    assert torch.allclose(ours, ref, atol=1e-5)
    x = g.strands[0].clone().requires_grad_(True)
    interp(x, torch.arange(0, 100, 9))[:5].sum().backward()
    used = torch.unique(interp.index[:5])
    assert x.grad[used].abs().sum() > 0  # gradients reach the guides it blends
    others = torch.ones(len(x), dtype=torch.bool)
    others[used] = False
    assert x.grad[others].abs().sum() == 0
