"""Guide -> dense upsampling (prior.densify): exact reproduction of constant fields,
bilinear blending, baldness, learned weight maps, the clearance lift."""

import numpy as np
import pytest
import torch

from prior.densify import ROOT_OFFSET, combine, method_weights, upsample
from prior.guide_grid import guide_map
from prior.head import DENSE_RES
from tests.prior.conftest import wavy, wavy_at_root


def test_constant_field_is_reproduced_exactly_in_the_global_frame(nb, guide_roots):
    roots, _, _ = guide_roots
    shape = wavy_at_root(wavy())
    guides = roots[:, None] + shape[None]  # every guide the same shape
    for method in ("nearest", "bilinear"):
        dense = upsample(guides, method=method, frame="global", keep_clearance=False)
        assert len(dense) == len(nb)
        expected_root = nb.roots + ROOT_OFFSET * nb.normals
        assert torch.allclose(dense.points[:, 0], expected_root, atol=1e-6)
        assert torch.allclose(dense.points - dense.points[:, :1], shape.expand_as(dense.points),
                              atol=1e-6)  # fmt: skip
        assert torch.equal(dense.root_uv, nb.uv)


def test_constant_field_along_the_normals_is_reproduced_in_the_scalp_frame(nb, guide_roots):
    roots, normals, _ = guide_roots
    s = torch.linspace(0, 0.05, 100)
    guides = roots[:, None] + normals[:, None] * s[None, :, None]  # straight out of the scalp
    for method in ("nearest", "bilinear"):
        dense = upsample(guides, method=method, frame="scalp", keep_clearance=False)
        expected = nb.normals[:, None] * s[None, :, None]
        assert torch.allclose(dense.points - dense.points[:, :1], expected, atol=1e-5)
        # copies as high above the scalp as their guides: the lift only moves them by
        # the 4 mm SDF grid's interpolation error
        lifted = upsample(guides, method=method, frame="scalp")
        assert torch.allclose(lifted.points - lifted.points[:, :1], expected, atol=1e-3)
    # in the global frame a nearest copy keeps the guide's direction instead
    dense = upsample(guides, method="nearest", frame="global")
    off = (dense.points[:, -1] - dense.points[:, 0]) / 0.05
    cos = (off * nb.normals).sum(1)
    assert cos.min() < 0.995


def test_bilinear_of_two_neighbouring_guides_lies_between_them(nb, guide_roots):
    roots, _, texels = guide_roots
    a, b = wavy_at_root(wavy(phase=0.0)), wavy_at_root(wavy(length=0.2, phase=2.0))
    left = torch.from_numpy(texels[:, 1] < 16)
    guides = roots[:, None] + torch.where(left[:, None, None], a[None], b[None])
    dense = upsample(guides, method="bilinear", frame="global", keep_clearance=False)
    # dense texels strictly between guide columns 15 and 16, all four neighbours on the scalp
    gx = nb.uv[:, 0] * 32 - 0.5
    sel = (gx > 15) & (gx < 16) & (nb.index >= 0).all(1)
    assert sel.sum() > 100
    t = (gx[sel] - 15)[:, None, None]
    disp = dense.points[sel] - dense.points[sel][:, :1]
    assert torch.allclose(disp, (1 - t) * a + t * b, atol=1e-6)
    # strictly between: not equal to either end, closer to the nearer one
    da, db = (disp - a).norm(dim=-1).mean(1), (disp - b).norm(dim=-1).mean(1)
    assert (da > 1e-4).all() and (db > 1e-4).all()
    tt = t[:, 0, 0]
    assert ((da < db) == (tt < 0.5)).all()
    # nearest takes one of the two
    near = upsample(guides, method="nearest", frame="global", keep_clearance=False)
    nd = near.points[sel] - near.points[sel][:, :1]
    is_a = (nd - a).abs().amax((1, 2)) < 1e-6
    is_b = (nd - b).abs().amax((1, 2)) < 1e-6
    assert (is_a | is_b).all() and (is_a == (tt < 0.5)).all()


def test_bald_guides_grow_no_dense_strands(nb, guide_roots):
    roots, _, texels = guide_roots
    guides = roots[:, None] + wavy_at_root(wavy())[None]
    bald = torch.from_numpy((texels[:, 0] >= 6) & (texels[:, 0] <= 11) & (texels[:, 1] >= 8)
                            & (texels[:, 1] <= 14))  # fmt: skip
    present = ~bald
    # dense texels in the bald patch: all neighbours bald (strictly inside) or nearest bald
    idx = nb.index.clamp(min=0)
    all_bald = (bald[idx] | (nb.index < 0)).all(1)
    nearest_bald = bald[idx.gather(1, nb.nearest[:, None])[:, 0]]
    assert all_bald.sum() > 1000
    for method in ("nearest", "bilinear"):
        dense = upsample(guides, present, method=method)
        uv = dense.root_uv
        gx, gy = uv[:, 0] * 32 - 0.5, uv[:, 1] * 24 - 0.5
        inside_patch = (gy > 6) & (gy < 11) & (gx > 8) & (gx < 14)
        assert not inside_patch.any(), method
        assert len(dense) <= len(nb) - int(all_bald.sum())
        if method == "nearest":
            assert len(dense) == len(nb) - int(nearest_bald.sum())
    # a lone bald guide leaves a bald spot around it (bilinear bald weight > 0.5)
    lone = torch.ones(len(roots), dtype=torch.bool)
    lone[int(np.flatnonzero((texels[:, 0] == 10) & (texels[:, 1] == 16))[0])] = False
    assert 20 < len(nb) - len(upsample(guides, lone)) < 81
    # all bald: nothing
    assert len(upsample(guides, torch.zeros(len(roots), dtype=torch.bool))) == 0


def test_combine_is_the_plug_in_point_for_a_learned_weight_map(nb, guide_roots):
    roots, _, _ = guide_roots
    g = torch.Generator().manual_seed(3)
    guides = roots[:, None] + torch.stack([wavy_at_root(wavy(phase=float(p)))
                                           for p in torch.rand(len(roots), generator=g) * 6])  # fmt: skip
    present = torch.rand(len(roots), generator=g) > 0.1
    for method in ("nearest", "bilinear"):
        w = method_weights(method)
        assert w.shape == (5, *DENSE_RES)
        a = combine(w, guides, present, bald=method)
        b = upsample(guides, present, method=method)
        assert torch.allclose(a.points, b.points, atol=1e-6)
    # batched weight maps; a missing neighbour's weight moves onto the bilinear channel
    w = torch.zeros(2, 5, *DENSE_RES)
    w[0, 4] = 1.0
    w[1, 0] = 1.0  # everything on corner 0
    out = combine(w, guides[None].expand(2, -1, -1, -1), present[None].expand(2, -1),
                  frame="global", keep_clearance=False)  # fmt: skip
    assert isinstance(out, list) and len(out) == 2 and len(out[0]) == len(out[1])
    bil = upsample(guides, present, frame="global", keep_clearance=False)
    assert torch.allclose(out[0].points, bil.points, atol=1e-6)
    h, w = DENSE_RES
    kept = torch.zeros(DENSE_RES, dtype=torch.bool)  # the dense texels that grew a strand
    kept[(bil.root_uv[:, 1] * h).long(), (bil.root_uv[:, 0] * w).long()] = True
    keep = kept[nb.texels[:, 0], nb.texels[:, 1]]
    assert int(keep.sum()) == len(bil)
    corner0 = nb.index[keep, 0]
    has0 = (corner0 >= 0) & present[corner0.clamp(min=0)]
    disp = guides - guides[:, :1]
    got = out[1].points - out[1].points[:, :1]
    assert has0.sum() > 10000 and (~has0).sum() > 100
    assert torch.allclose(got[has0], disp[corner0[has0]], atol=1e-6)
    assert torch.allclose(got[~has0], (bil.points - bil.points[:, :1])[~has0], atol=1e-6)
    with pytest.raises(ValueError):
        combine(torch.zeros(4, *DENSE_RES), guides)


def test_upsampling_a_synthetic_groom(head):
    from prior.refine import penetration_permille
    from prior.synth import generate

    g = generate("side_part", 1000, roots="guide")
    nearest = upsample(g.strands, method="nearest")
    bilinear = upsample(g.strands, method="bilinear")
    assert len(nearest) == len(bilinear) > 25000
    assert torch.isfinite(bilinear.points).all()
    # roots on the scalp, lengths like the guides'
    assert head.sdf(bilinear.points[:, 0]).abs().max() < 1e-3
    lg = g.strands.lengths().median()
    assert abs(float(nearest.lengths().median() / lg) - 1) < 0.1
    # a parting line: bilinear blends opposite guides into the head, nearest does not
    assert penetration_permille(nearest) <= penetration_permille(bilinear)


def test_transported_copies_keep_their_guides_clearance(nb, head):
    """A bun's guides hug the scalp: copied a guide texel away they cut into the
    head unless each copy is lifted to its guide's height above the scalp."""
    from prior.densify import CLEARANCE_CAP, guide_clearance, transported_neighbours
    from prior.refine import penetration_permille
    from prior.synth import generate

    g = generate("bun", 1_000_001, roots="guide", head=head)
    assert penetration_permille(g.strands.points, head, per="strand") == 0.0
    lifted = upsample(g.strands, texels=g.texels, method="nearest", head=head)
    plain = upsample(g.strands, texels=g.texels, method="nearest", head=head, keep_clearance=False)
    assert penetration_permille(plain, head, per="strand") > 20.0
    assert penetration_permille(lifted, head, per="strand") == 0.0
    assert torch.equal(lifted.points[:, 0], plain.points[:, 0])  # roots never move

    gmap = guide_map(g.strands, texels=g.texels, head=head)
    floor = guide_clearance(gmap, head)
    assert float(floor.max()) <= CLEARANCE_CAP
    sel = torch.arange(0, len(nb), 7)
    x0 = transported_neighbours(gmap, nb, sel, "scalp", None, head)
    x1 = transported_neighbours(gmap, nb, sel, "scalp", floor, head)
    base = (nb.roots[sel] + ROOT_OFFSET * nb.normals[sel])[:, None, None]
    moved = (x1 - x0).norm(dim=-1) > 0  # (n, 4, 100)
    assert bool(moved.any()) and not bool(moved[..., 0].any())
    want = floor[nb.index[sel].clamp(min=0)]
    # only the points below their floor move, and they end up near it (one step on a 4 mm grid)
    assert bool((head.sdf(x0 + base)[moved] < want[moved]).all())
    assert float((want - head.sdf(x1 + base))[moved].max()) < 1e-3
    on = (nb.index[sel] >= 0) & gmap.present[nb.index[sel].clamp(min=0)]
    assert not bool(moved[~on].any())  # corners off the guide scalp are not worked on
    # copies keep their length to a few per cent (the lift moves points across the strand)
    length = lambda x: (x[..., 1:, :] - x[..., :-1, :]).norm(dim=-1).sum(-1)  # noqa: E731
    change = (length(x1) / length(x0) - 1.0)[on]
    assert float(change.abs().mean()) < 0.02


def test_unknown_frame_is_refused(guide_roots):
    roots, normals, _ = guide_roots
    guides = roots[:, None] + normals[:, None] * torch.linspace(0, 0.05, 100)[None, :, None]
    with pytest.raises(ValueError, match="frame must be one of"):
        upsample(guides, frame="tangent")


# ---------------------------------------------------------------- detail (curls, waves)


def _turning(points: torch.Tensor) -> float:
    """Mean angle (degrees) between successive segments of ``points (N, L, 3)``."""
    t = points[:, 1:] - points[:, :-1]
    t = t / t.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    return float(torch.rad2deg(torch.acos((t[:, 1:] * t[:, :-1]).sum(-1).clamp(-1, 1))).mean())


def test_strand_detail_of_a_straight_strand_is_zero_and_of_a_ripple_the_ripple():
    from prior.densify import strand_detail

    s = torch.linspace(0, 0.2, 100, dtype=torch.float64)
    straight = torch.stack([0.3 * s, 0.1 * s, -s], -1)[None]  # 0.2 m, not along an axis
    assert strand_detail(straight, 0.01).abs().max() < 1e-12
    ripple = 0.003 * torch.sin(2 * torch.pi * s / 0.02)  # 2 cm wavelength, 3 mm amplitude
    wavy = straight.clone()
    wavy[0, :, 0] += ripple
    detail = strand_detail(wavy, 0.01)[0]
    assert detail[0].abs().max() == 0  # the root never moves
    # a 2 cm wave is nearly all detail at sigma 1 cm (the smoothing keeps
    # exp(-2 pi^2 sigma^2 / lambda^2) = 0.7 % of it; sigma is in arc length, longer here)
    assert torch.allclose(detail[5:-5, 0], ripple[5:-5], atol=0.15 * 0.003)
    assert detail[:, 1:].abs().max() < 1e-4
    # a 1 m bend is shape, not detail
    slow = straight.clone()
    slow[0, :, 0] += 0.05 * torch.sin(2 * torch.pi * s / 1.0)
    assert strand_detail(slow, 0.01).abs().max() < 2e-4


def test_strand_detail_checks_its_input():
    from prior.densify import strand_detail

    with pytest.raises(ValueError, match="x must be"):
        strand_detail(torch.zeros(4, 100), 0.01)
    with pytest.raises(ValueError, match="sigma"):
        strand_detail(torch.zeros(4, 100, 3), 0.0)


def test_detail_is_kept_where_neighbours_disagree_and_changes_nothing_where_they_agree(
    nb, guide_roots
):
    from prior.synth import generate

    roots, normals, _ = guide_roots
    s = torch.linspace(0, 0.05, 100)
    alike = roots[:, None] + normals[:, None] * s[None, :, None]  # no detail to lose
    for method in ("nearest", "bilinear"):
        a = upsample(alike, method=method, keep_clearance=False)
        b = upsample(alike, method=method, keep_clearance=False, detail_sigma=0.01)
        assert torch.allclose(a.points, b.points, atol=1e-5)
    g = generate("short_curly", 1000, roots="guide")
    guides = _turning(g.strands.points)
    nearest = upsample(g.strands, method="nearest")
    kept = upsample(g.strands, method="bilinear", detail_sigma=0.01)
    whole = upsample(g.strands, method="bilinear")
    # one-hot weights copy the whole strand either way
    assert torch.allclose(nearest.points, upsample(g.strands, method="nearest",
                                                   detail_sigma=0.01).points, atol=1e-5)  # fmt: skip
    # blending curls of unrelated phase straightens them; the kept detail does not
    assert _turning(whole.points) < 0.93 * guides
    assert _turning(kept.points) > 0.97 * guides
    assert torch.equal(kept.points[:, 0], whole.points[:, 0])  # roots never move
