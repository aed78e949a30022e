"""recon.objective: the bilinear guide interpolation the image terms see equals
prior.densify's, and its gradients reach only the guides it blends; the
orientation term compares dominant orientations."""

import pytest
import torch

from recon.objective import BilinearGuides
from tests.recon.views_scene import plane_view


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


def _straight_strands(angles_deg) -> torch.Tensor:
    """``(N, 100, 3)`` 16 cm strands in the z = 0 plane across the view's
    centre square (8 cm wide), at the given angles from the image's u axis,
    their centres spread over 12 cm."""
    import math

    t = torch.linspace(-0.08, 0.08, 100)
    out = []
    for i, a in enumerate(angles_deg):
        y = -0.06 + 0.12 * i / max(len(angles_deg) - 1, 1)
        d = torch.tensor([math.cos(math.radians(a)), math.sin(math.radians(a)), 0.0])
        out.append(torch.tensor([0.0, y, 0.0]) + t[:, None] * d)
    return torch.stack(out)


def test_orientation_term_compares_the_strands_dominant_orientation():
    """Strands that cross their neighbours at +-25 degrees around the measured
    0 degrees are what a photo's hair looks like: the dominant-orientation
    term does not charge them, the nearest-segment term charges sin²(25°)
    per pixel; both charge a groom combed the wrong way alike."""
    import math

    from recon.config import ObjectiveConfig
    from recon.objective import Objective
    from recon.orientation.config import OrientationConfig

    view = plane_view()
    crossing = _straight_strands([25.0 if i % 2 else -25.0 for i in range(80)])
    combed = _straight_strands([0.0] * 80)
    wrong = _straight_strands([25.0] * 80)
    terms = {}
    for sigma in (0.0, OrientationConfig().footprint):
        obj = Objective([view], torch.ones(3), None, ObjectiveConfig(orientation_sigma=sigma))
        for name, pts in (("crossing", crossing), ("combed", combed), ("wrong", wrong)):
            terms[sigma > 0, name] = float(obj.view_terms(pts, view)["orientation"])
    s25 = math.sin(math.radians(25.0)) ** 2
    assert terms[False, "crossing"] == pytest.approx(s25, abs=0.03)
    assert terms[True, "crossing"] < 0.01
    for local in (False, True):
        assert terms[local, "combed"] < 0.03
        assert terms[local, "wrong"] == pytest.approx(s25, abs=0.03)
