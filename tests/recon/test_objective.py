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


def test_spread_views_picks_axes_far_apart():
    import numpy as np

    from recon.camera import orbit_cameras
    from recon.objective import spread_views

    cams = orbit_cameras(16, 64, seed=0)
    pick = spread_views(cams, 4)
    assert len(set(pick)) == 4 and 0 in pick and pick == sorted(pick)
    axes = np.stack([np.asarray(cams[i].R)[2] for i in pick])
    cos = np.clip(axes @ axes.T, -1, 1)[~np.eye(4, dtype=bool)]
    assert np.degrees(np.arccos(cos)).min() > 45  # no two of them look the same way
    assert spread_views(cams, 40) == list(range(16))
