"""prior.synth.mixed: recipes across the scalp, strays, deformation, and the
consistency of mixed grooms between root sets."""

import numpy as np
import pytest

from prior.groom_stats import strand_lengths
from prior.synth import CATEGORIES, RECIPES, generate, style_for
from prior.synth.engine import Roots
from prior.synth.mixed import (
    LAYOUTS,
    MIXED,
    deform,
    region_owner,
    scaled_length,
    settle,
    stray,
    with_spiral,
)
from prior.synth.noise import uv_keys


def _scalp_roots(head, res=(24, 32)) -> Roots:
    pos, nrm, uv = head.scalp(res).roots()
    return Roots(pos.astype(np.float64), nrm.astype(np.float64), uv.astype(np.float64))


def test_mixed_is_a_category_but_not_a_recipe():
    # the fit's candidate bank and the retrieval baseline iterate the recipes
    assert "mixed" in CATEGORIES and "mixed" not in RECIPES
    assert len(CATEGORIES) == len(RECIPES) + 1


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_layout_splits_the_scalp_into_its_parts(head, layout):
    roots = _scalp_roots(head)
    for parts in (1, 2, 3):
        owner = region_owner(layout, parts, seed=4)(roots)
        assert owner.min() >= 0 and owner.max() <= parts - 1
        share = np.bincount(owner, minlength=parts) / len(owner)
        assert (share > 0.02).all(), (layout, parts, share)  # no part is empty


def test_a_two_part_groom_grows_each_part_with_its_own_recipe(head):
    from prior.synth.engine import grow

    seed = next(s for s in range(50) if int(MIXED.sample(s)["parts"]) == 2)
    quiet = {"flyaways": 0.0, "cross": 0.0, "deform": 0.0}
    _, mixed = style_for("mixed", seed, quiet)
    plain = generate("mixed", seed, roots="guide", head=head, params=quiet)
    index = {tuple(t): i for i, t in enumerate(np.argwhere(head.scalp((24, 32)).mask))}
    roots = _scalp_roots(head).subset(np.array([index[tuple(t)] for t in plain.texels]))
    owner = mixed.owner(roots)
    assert set(owner) == {0, 1}
    for k, (style, sub) in enumerate(zip(mixed.styles, mixed.seeds, strict=True)):
        # with no strays or deformation, a part is its own recipe's groom (up
        # to the last head push, which may move a point by a millimetre)
        mine = owner == k
        own = grow(style, roots.subset(mine), head, sub)
        err = np.abs(plain.strands.points.numpy()[mine] - own).max(axis=(1, 2))
        assert np.median(err) < 2e-4 and err.max() < 2e-3


def test_a_strand_does_not_depend_on_the_other_roots_grown_with_it(head):
    """Randomness is keyed to the root's UV and space, so the guide, dense and
    random-root sets of one groom agree: here a subset of the guide roots grown
    alone gives the same strands as grown with all the others."""
    roots = _scalp_roots(head)
    part = np.arange(0, len(roots), 3)
    for seed in (0, 5):
        _, mixed = style_for("mixed", seed)
        every = mixed.grow(roots, head)[part]
        alone = mixed.grow(roots.subset(part), head)
        err = np.abs(every - alone).max(axis=(1, 2))
        # A point pushed out of the head from deep inside may land in another
        # cell of the SDF grid after a last-digit difference of the batched
        # arithmetic, and the head's gradient jumps between cells: allow a
        # rare strand to differ by a millimetre or so.
        assert (err > 1e-4).mean() < 0.02 and err.max() < 3e-3


def test_settle_restores_lengths_and_keeps_strands_outside_the_head(head):
    g = generate("lob", 2, roots=300, head=head).strands.points.numpy().astype(np.float64)
    moved = deform(g, seed=3, amount=0.08, wind=0.5)
    assert np.abs(moved - g).max() > 0.03  # the tips really moved
    out = settle(moved, head, reference=g)
    ratio = strand_lengths(out) / strand_lengths(g)
    # lengths are restored; the head push afterwards folds a few strands a little
    assert np.quantile(np.abs(ratio - 1), 0.95) < 0.01 and np.abs(ratio - 1).max() < 0.1
    np.testing.assert_array_equal(out[:, 0], g[:, 0])  # roots stay
    import torch

    depth = head.sdf(torch.from_numpy(out.reshape(-1, 3)).float()).numpy()
    assert (depth > -1e-3).mean() > 0.999


def test_strays_bend_a_share_of_strands_and_stay_bounded(head):
    g = generate("long_straight", 1, roots=2000, head=head)
    pts = g.strands.points.numpy().astype(np.float64)
    keys = uv_keys(g.strands.root_uv.numpy())
    out = stray(pts, keys, seed=0, flyaways=0.05, cross=0.0)
    tip = np.linalg.norm(out[:, -1] - pts[:, -1], axis=-1)
    share = (tip > 1e-6).mean()
    assert 0.03 < share < 0.07  # about the asked 5 %
    assert tip.max() <= 0.08 + 1e-9  # at most 8 cm at the tip
    crossed = stray(pts, keys, seed=0, flyaways=0.0, cross=0.01)
    drift = np.linalg.norm(crossed[:, -1] - pts[:, -1], axis=-1)
    assert (drift > 0).mean() > 0.95 and 0.002 < np.median(drift) < 0.02
    assert drift.max() < 0.08  # |normal| x the wobble's range of 2 stays below 8 x
    np.testing.assert_array_equal(stray(pts, keys, 0, 0.0, 0.0), pts)


def test_length_scaling_is_capped_and_spirals_only_join_uncurled_styles(head):
    _, style = style_for("long_straight", 0)
    roots = _scalp_roots(head)
    long = scaled_length(style, 3.0).length(roots)
    assert long.max() == pytest.approx(0.8)
    _, curly = style_for("long_curly", 0)
    assert with_spiral(curly, 0.005, 0.06, 0.1) is curly
    wavy = with_spiral(style, 0.005, 0.06, 0.1)
    assert wavy.curl_radius == 0.005 and wavy.clump_size > 0


def test_mixed_grooms_span_more_than_the_recipes(head):
    """Across seeds the mixed category combines several recipes and reaches
    lengths past any one recipe's range, as people's hair does."""
    parts, lengths = [], []
    for seed in range(8):
        g = generate("mixed", seed, roots=400, head=head)
        _, m = style_for("mixed", seed)
        parts.append(len(m.styles))
        lengths.append(np.median(strand_lengths(g.strands.points.numpy())))
        assert np.isfinite(g.strands.points.numpy()).all()
    assert max(parts) >= 2 and min(parts) == 1
    assert max(lengths) > 0.3


def test_bare_scalp_and_root_angles_vary_like_real_grooms(head):
    from prior.synth.mixed import bare_scalp, with_lift

    roots = _scalp_roots(head)
    assert not bare_scalp(0.0, 0.0, seed=1)(roots).any()
    band = bare_scalp(0.3, 0.0, seed=1)(roots)
    assert 0.25 < band.mean() < 0.35  # the asked share of the template scalp
    # the band is contiguous: most bare roots have bare neighbours
    from scipy.spatial import cKDTree

    _, nb = cKDTree(roots.positions).query(roots.positions[band], k=5)
    assert band[nb[:, 1:]].mean() > 0.7
    sparse = bare_scalp(0.0, 0.5, seed=1)(roots)
    assert 0.4 < sparse.mean() < 0.6
    # the same band for a subset of the roots (keyed to position, not index)
    np.testing.assert_array_equal(bare_scalp(0.3, 0.5, 1)(roots.subset(slice(0, 50))),
                                  bare_scalp(0.3, 0.5, 1)(roots)[:50])  # fmt: skip
    _, style = style_for("bob", 0)
    flat, upright = with_lift(style, -0.3, 0.35), with_lift(style, 0.4, 0.35)
    cos = {}
    for name, s in (("flat", flat), ("upright", upright)):
        from prior.synth.engine import grow

        pts = grow(s, roots, head, 0)
        first = pts[:, 1] - pts[:, 0]
        first /= np.linalg.norm(first, axis=1, keepdims=True)
        cos[name] = np.median((first * roots.normals).sum(1))
    assert cos["flat"] < 0.3 < 0.6 < cos["upright"]
