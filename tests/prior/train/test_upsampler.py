"""prior.train.upsampler: the training pairs and crops against the full dense
maps, the penetration term, and which losses move the generator and the
discriminator."""

from __future__ import annotations

import pytest
import torch

from prior.densify import combine
from prior.guide_grid import neighbours
from prior.head import DENSE_RES
from prior.synth import generate
from prior.upsampler import (
    CODE_CHANNELS,
    Upsampler,
    UpsamplerConfig,
    blend_codes,
    low_frequency_code,
)


@pytest.mark.parametrize("category", ["centre_part", "bun"])
def test_scalp_frame_codes_are_the_codes_of_densified_strands(category):
    """Training blends the neighbours turned into the scalp frame and lifted to
    their guides' clearance: the codes it makes equal those of
    prior.densify.combine's strands (a bun's scalp-hugging guides are lifted a lot)."""
    from prior.guide_grid import guide_map
    from prior.train.upsampler import scalp_frame_neighbours, training_pair

    groom = generate(category, 1_000_000, roots="guide")
    nb = neighbours(DENSE_RES)
    gmap = guide_map(groom.strands, texels=groom.texels)
    pair = training_pair(gmap.strands, gmap.present, torch.zeros(0, 144),
                         torch.zeros(0, dtype=torch.bool), bands=8)  # fmt: skip
    assert pair.lift_codes.shape[0] > 100 and (pair.lift_index >= 0).sum() == len(pair.lift_codes)
    w = torch.rand(5, *DENSE_RES, generator=torch.Generator().manual_seed(1)) * 0.5
    dense = combine(w, groom.strands, texels=groom.texels, frame="scalp")
    x, here, bil = scalp_frame_neighbours(pair, nb, torch.arange(len(nb)))
    mine = blend_codes(nb.gather(w[None]), x, here, bil)[0]
    lookup = {tuple(t): i for i, t in enumerate(nb.uv.numpy().round(6).tolist())}
    rows = [lookup[tuple(t)] for t in dense.root_uv.numpy().round(6).tolist()]
    torch.testing.assert_close(mine[rows], low_frequency_code(dense.points), atol=2e-6, rtol=1e-4)
    unlifted = combine(w, groom.strands, texels=groom.texels, frame="scalp", keep_clearance=False)
    assert (low_frequency_code(unlifted.points) - mine[rows]).abs().max() > 1e-3
    glob = combine(w, groom.strands, texels=groom.texels, frame="global")
    assert (low_frequency_code(glob.points) - mine[rows]).abs().max() > 1e-3  # frames differ


def test_penetration_term_measures_depth_inside_the_head():
    from prior.head import template_head
    from prior.train.upsampler import penetration_mm

    head = template_head()
    scalp = head.scalp(DENSE_RES)
    roots = torch.from_numpy(scalp.positions[scalp.mask][:6]).float()
    normals = torch.from_numpy(scalp.normals[scalp.mask][:6]).float()
    t = torch.linspace(0, 0.05, 100)[None, :, None]
    inward = low_frequency_code(roots[:, None] - t * normals[:, None], bands=8)
    outward = low_frequency_code(roots[:, None] + t * normals[:, None], bands=8)
    as_map = lambda c: c.T.reshape(1, -1, 2, 3)  # noqa: E731  (6 texels as a 2 x 3 map)
    r, m = roots.T.reshape(1, 3, 2, 3), torch.ones(1, 1, 2, 3)
    deep = penetration_mm(as_map(inward), r, m, head.sdf)
    assert 5.0 < float(deep) < 30.0  # points 0..5 cm along the inward normal: mean depth mm
    assert float(penetration_mm(as_map(outward), r, m, head.sdf)) == 0.0
    assert float(penetration_mm(as_map(inward), r, torch.zeros(1, 1, 2, 3), head.sdf)) == 0.0
    c = as_map(inward).clone().requires_grad_(True)
    penetration_mm(c, r, m, head.sdf).backward()
    assert c.grad is not None and c.grad.abs().max() > 0


def test_training_crops_hold_the_full_maps_values():
    """crop_maps puts each texel's features, neighbour codes ((4, C) layout),
    blend and truth where the full dense map has them."""
    from prior.guide_grid import guide_map
    from prior.train.upsampler import (
        crop_maps,
        fit_code_statistics,
        scalp_frame_neighbours,
        training_pair,
    )

    groom = generate("centre_part", 1_000_000, roots="guide")
    nb = neighbours(DENSE_RES)
    gmap = guide_map(groom.strands, texels=groom.texels)
    codes = low_frequency_code(gmap.strands)
    truth = torch.randn(len(nb), codes.shape[-1])
    pair = training_pair(gmap.strands, gmap.present, truth, torch.ones(len(nb), dtype=torch.bool),
                         bands=8)  # fmt: skip
    up = Upsampler(UpsamplerConfig(width=4, kernel=3))
    fit_code_statistics(up, [pair])
    r0, c0, size = 80, 100, (32, 48)
    m = crop_maps(pair, nb, up, r0, c0, size)
    t = nb.texels
    inside = (t[:, 0] >= r0) & (t[:, 0] < r0 + 32) & (t[:, 1] >= c0) & (t[:, 1] < c0 + 48)
    sel = torch.nonzero(inside)[:, 0]
    loc = t[sel] - torch.tensor([r0, c0])
    x, here, bil = scalp_frame_neighbours(pair, nb, torch.arange(len(nb)))
    feats = up.features(codes[None], gmap.present[None], nb.index, nb.weights, nb.distance)
    at = lambda v: v[..., loc[:, 0], loc[:, 1]]  # noqa: E731
    torch.testing.assert_close(at(m["features"]).T, feats[0, sel])
    torch.testing.assert_close(at(m["roots"]).T, nb.roots[sel] + 2e-4 * nb.normals[sel])
    torch.testing.assert_close(at(m["x"]).permute(2, 0, 1), x[0, sel])
    torch.testing.assert_close(at(m["here"]).T, here[0, sel])
    torch.testing.assert_close(at(m["bilinear"]).T, bil[0, sel])
    torch.testing.assert_close(at(m["truth"]).T, truth[sel])
    assert int(m["scalp"].sum()) == len(sel) == int(m["mask"].sum())


def test_generator_and_discriminator_follow_only_their_own_losses():
    from prior.train.upsampler import UpsamplerGAN, UpsamplerLossConfig

    torch.manual_seed(0)
    m = UpsamplerGAN(UpsamplerConfig(width=4, kernel=3), UpsamplerLossConfig(rec_weight=0.0))
    torch.nn.init.normal_(m.generator.net.out.weight, std=0.1)
    b, h, w, c = 2, 12, 16, CODE_CHANNELS
    batch = {
        "features": torch.randn(b, 5 * c + 12, h, w),
        "x": torch.randn(b, 4, c, h, w) * 1e-3,
        "here": torch.ones(b, 4, h, w),
        "bilinear": torch.randn(b, c, h, w) * 1e-3,
        "truth": torch.randn(b, c, h, w) * 1e-3,
        "mask": torch.ones(b, 1, h, w),
        "scalp": torch.ones(b, 1, h, w),
        "roots": torch.full((b, 3, h, w), 0.02) + torch.tensor([0.0, 0.3, 0.0])[:, None, None],
    }
    losses = m(batch)
    assert "pen" in losses  # (roots above the head: nothing inside)
    losses["adv"].backward(retain_graph=True)
    assert all(p.grad is None or p.grad.abs().max() == 0 for p in m.discriminator.parameters())
    assert any(p.grad is not None and p.grad.abs().max() > 0 for p in m.generator.parameters())
    m.zero_grad(set_to_none=True)
    losses["d"].backward()
    assert all(p.grad is None or p.grad.abs().max() == 0 for p in m.generator.parameters())
    assert any(p.grad is not None and p.grad.abs().max() > 0 for p in m.discriminator.parameters())


def test_training_pair_of_guides_that_need_no_lift():
    """Guides standing straight off the scalp: no transported copy sinks below its
    guide's clearance, so the pair has no lift (and building it does not fail)."""
    from prior.head import GUIDE_RES, template_head
    from prior.train.upsampler import training_pair

    scalp = template_head().scalp(GUIDE_RES)
    pos = torch.from_numpy(scalp.positions[scalp.mask]).float()
    nrm = torch.from_numpy(scalp.normals[scalp.mask]).float()
    guides = pos[:, None] + nrm[:, None] * torch.linspace(0.01, 0.05, 100)[None, :, None]
    guides[:, 0] = pos
    pair = training_pair(guides, torch.ones(len(pos), dtype=torch.bool), torch.zeros(0, 144),
                         torch.zeros(0, dtype=torch.bool), bands=8)  # fmt: skip
    assert pair.lift_codes.shape == (0, 144) and bool((pair.lift_index == -1).all())
