"""prior.guide_grid: the dense texels' guide neighbours and guide maps of strands."""

import pytest
import torch

from prior import GroomfitError
from prior.densify import upsample
from prior.guide_grid import guide_map
from prior.head import DENSE_RES
from prior.strands import Strands
from tests.prior.conftest import wavy, wavy_at_root


def test_neighbours_cover_the_dense_scalp(nb, head):
    scalp = head.scalp(DENSE_RES)
    assert len(nb) == scalp.num_roots and 25000 < len(nb) < 26500
    assert torch.allclose(nb.weights.sum(1), torch.ones(len(nb)), atol=1e-5)
    assert ((nb.index >= 0) | (nb.weights == 0)).all()
    assert (nb.index.max() < len(nb.guide_normals)) and (nb.distance <= 2**0.5 + 1e-5).all()
    # the centre dense texel of each 9x9 block sits on its guide: weight 1, distance 0
    centre = (nb.texels[:, 0] % 9 == 4) & (nb.texels[:, 1] % 9 == 4)
    on = nb.weights[centre].max(1).values
    assert (on > 1 - 1e-5).float().mean() > 0.95
    assert (nb.distance[centre].min(1).values < 1e-5).all()
    # maps <-> per-texel values
    vals = torch.randn(2, len(nb), 3)
    assert torch.equal(nb.gather(nb.scatter(vals)), vals)


def test_guides_from_a_file_land_on_their_texels(guide_roots, head):
    roots, _, texels = guide_roots
    shapes = torch.stack([wavy_at_root(wavy(phase=0.1 * i)) for i in range(len(roots))])
    guides = roots[:, None] + shapes
    order = torch.randperm(len(roots), generator=torch.Generator().manual_seed(0))
    keep = order[: len(order) - 30]  # 30 guides missing -> not present
    gm = guide_map(Strands(guides[keep]))
    assert int(gm.present.sum()) == len(keep)
    assert torch.equal(gm.strands[keep], guides[keep])
    # texels given explicitly, as (row, col)
    gm2 = guide_map(guides[keep], texels=torch.from_numpy(texels)[keep])
    assert torch.equal(gm2.present, gm.present) and torch.equal(gm2.strands, gm.strands)
    # the same dense groom either way
    a = upsample(Strands(guides[keep]))
    b = upsample(gm.strands, gm.present)
    assert torch.equal(a.points, b.points)
    # roots off the template scalp are refused with one line
    with pytest.raises(GroomfitError, match="not on the template head's scalp"):
        guide_map(Strands(guides + torch.tensor([0.0, 0.0, 0.05])))
    with pytest.raises(GroomfitError, match="not on the template head's scalp"):
        # on the head surface but on the face, below the hairline
        face = torch.tensor([0.0, -0.05, 0.095])
        guide_map(Strands(face + shapes[:5]))
