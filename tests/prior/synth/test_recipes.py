"""prior.synth recipes: 24+ categories, valid seeded guide and dense grooms, no vertex
inside the head, baldness, parameters, and the curl radii and lengths of their styles."""

import numpy as np
import pytest

from prior import GroomfitError
from prior.groom_stats import curl_radii, strand_lengths
from prior.head import DENSE_RES, GUIDE_RES
from prior.synth import RECIPES, generate, style_for

BALD = {"undercut", "mohawk", "receding", "crown_bald"}


def test_at_least_24_categories_with_4_parameters():
    assert len(RECIPES) >= 24
    for name, r in RECIPES.items():
        assert len(r.params) >= 4, name
        for lo, hi in r.params.values():
            assert lo < hi


@pytest.mark.parametrize("category", list(RECIPES))
def test_guide_groom_is_valid_and_deterministic(category, head):
    a = generate(category, 5, roots="guide", head=head)
    b = generate(category, 5, roots="guide", head=head)
    pts = a.strands.points.numpy()
    assert np.array_equal(pts, b.strands.points.numpy())
    assert pts.shape[1:] == (100, 3) and len(pts) > 0 and np.isfinite(pts).all()
    scalp = head.scalp(GUIDE_RES)
    # one strand per non-bald scalp texel, rooted on it
    assert len(pts) + int(a.baldness.sum()) == scalp.num_roots
    np.testing.assert_allclose(pts[:, 0], scalp.positions[tuple(a.texels.T)], atol=5e-4)
    assert not a.baldness[~scalp.mask].any()
    assert (a.baldness.sum() > 0) == (category in BALD)
    assert a.params == b.params and set(a.params) == set(RECIPES[category].params)
    # different seeds are different grooms
    c = generate(category, 6, roots="guide", head=head)
    assert not np.array_equal(pts[: len(c.strands)], c.strands.points.numpy()[: len(pts)])


@pytest.mark.parametrize("category", list(RECIPES))
def test_no_vertex_inside_the_head(category, head):
    g = generate(category, 1, roots=600, head=head)
    pts = g.strands.points.numpy().reshape(-1, 3)
    rng = np.random.default_rng(0)
    sample = pts[rng.choice(len(pts), 4000, replace=False)]
    inside = head.mesh.contains(sample)  # ray-cast inside test, independent of the SDF
    assert inside.mean() < 0.0005, f"{inside.sum()} of 4000 sampled vertices inside the head"


def test_dense_and_guide_agree_where_roots_coincide(head):
    """Dense texel (9r+4, 9c+4) has the same UV as guide texel (r, c)."""
    guide = generate("long_wavy", 2, roots="guide", head=head)
    dense = generate("long_wavy", 2, roots="dense", head=head)
    assert len(dense.strands) == head.scalp(DENSE_RES).num_roots
    lookup = {tuple(t): i for i, t in enumerate(dense.texels)}
    pairs = [
        (i, lookup[(9 * r + 4, 9 * c + 4)])
        for i, (r, c) in enumerate(guide.texels)
        if (9 * r + 4, 9 * c + 4) in lookup
    ]
    assert len(pairs) > 250
    gi, di = np.array(pairs).T
    np.testing.assert_allclose(
        guide.strands.points.numpy()[gi], dense.strands.points.numpy()[di], atol=1e-5
    )


def test_random_roots_avoid_bald_areas(head):
    g = generate("crown_bald", 3, roots=2000, head=head)
    assert len(g.strands) == 2000
    _, style = style_for("crown_bald", 3)
    from prior.synth.engine import Roots

    pts = g.strands.points.numpy()
    roots = Roots(pts[:, 0].astype(np.float64), np.zeros((2000, 3)), g.strands.root_uv.numpy())
    assert not style.bald(roots).any()
    again = generate("crown_bald", 3, roots=2000, head=head)
    assert np.array_equal(pts, again.strands.points.numpy())


def test_param_overrides_and_errors(head):
    a = generate("bob", 0, params={"cut_height": -0.05}, head=head)
    b = generate("bob", 0, params={"cut_height": -0.09}, head=head)
    assert a.params["cut_height"] == -0.05
    # a higher cut gives shorter strands
    la = np.linalg.norm(np.diff(a.strands.points.numpy(), axis=1), axis=-1).sum(1)
    lb = np.linalg.norm(np.diff(b.strands.points.numpy(), axis=1), axis=-1).sum(1)
    assert np.median(la) < np.median(lb)
    with pytest.raises(GroomfitError, match="no parameter"):
        generate("bob", 0, params={"nope": 1.0}, head=head)
    with pytest.raises(GroomfitError, match="unknown category"):
        generate("beehive", 0, head=head)
    with pytest.raises(GroomfitError, match="roots must be"):
        generate("bob", 0, roots="some", head=head)


@pytest.mark.parametrize("category", ["long_curly", "afro", "coily_short", "short_curly"])
def test_curly_categories_have_3_to_15_mm_curls(category, head):
    for seed in (0, 1):
        g = generate(category, seed, roots=400, head=head)
        r = np.median(curl_radii(g.strands.points.numpy())) * 1000
        assert 3.0 <= r <= 15.0, f"{category} seed {seed}: {r:.1f} mm"


@pytest.mark.parametrize("category", ["long_straight", "long_wavy", "long_curly"])
def test_long_categories_reach_40_cm(category, head):
    g = generate(category, 0, roots=400, head=head)
    assert strand_lengths(g.strands.points.numpy()).max() >= 0.40


def test_shoulder_wavy_has_the_real_harolongo_grooms_waves(head):
    # harolongo.data: median length 23.4 cm, curl radius 3.9 mm, 4 turns per strand
    for seed in (0, 1):
        pts = generate("shoulder_wavy", seed, roots=400, head=head).strands.points.numpy()
        length = np.median(strand_lengths(pts))
        r = np.median(curl_radii(pts)) * 1000
        assert 0.19 <= length <= 0.32 and 2.5 <= r <= 5.5, (
            f"seed {seed}: {length:.3f} m, {r:.1f} mm"
        )
