"""recon.geometry.growth and stage 5b (recon.geometry.growth.grow_strands): strands grown
through the line field and the per-strand choice by evidence."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from prior import GroomfitError
from recon.geometry import HairGeometry
from recon.geometry.growth import (
    OrientationField,
    choose,
    evidence,
    grow,
    grow_guides,
    grow_strands,
    regrow,
)
from recon.geometry.volume import Volume

VOXEL = 0.002


def _box_volume() -> Volume:
    """A 4 x 20 x 4 cm box of hair, voxel (0, 0, 0) at the origin."""
    occ = np.ones((20, 100, 20), dtype=bool)
    return Volume(occ, np.zeros(3), VOXEL)


def _falling_lines(volume: Volume) -> tuple[np.ndarray, np.ndarray]:
    """Line points on the box's x faces, every tangent vertical (undirected)."""
    lo, hi = volume.bounds()
    y, z = np.meshgrid(np.arange(lo[1], hi[1], 0.002), np.arange(lo[2], hi[2], 0.002))
    pts = [np.stack([np.full(y.size, x), y.ravel(), z.ravel()], 1) for x in (lo[0], hi[0])]
    pts = np.concatenate(pts)
    sign = np.where(np.arange(len(pts)) % 2 == 0, 1.0, -1.0)  # undirected: either sign
    return pts, np.stack([np.zeros(len(pts)), sign, np.zeros(len(pts))], 1)


@pytest.fixture(scope="module")
def box():
    vol = _box_volume()
    pts, tan = _falling_lines(vol)
    return vol, pts, tan, OrientationField(vol, pts, tan)


def test_field_carries_the_surface_direction_inside(box):
    vol, _, _, field = box
    inner = torch.tensor([[0.02, 0.1, 0.02], [0.01, 0.05, 0.03]])
    t = field.tensor(inner)
    assert torch.allclose(t[:, 1, 1], torch.ones(2), atol=1e-5)  # all weight on y y
    assert t.abs().sum() == pytest.approx(2.0, abs=1e-4)
    outside = torch.tensor([[0.02, -0.05, 0.02]])
    assert not field.inside(outside).any() and field.tensor(outside).abs().sum() == 0
    assert field.inside(inner).all()


def test_grown_strands_follow_the_field_down_to_the_volume_edge(box):
    vol, _, _, field = box
    top = vol.bounds()[1][1]
    roots = torch.tensor([[0.01, top - 0.001, 0.01], [0.03, top - 0.001, 0.02]])
    # start 40 degrees off the field, pointing down: the strand turns to the field
    start = torch.tensor([[np.sin(0.7), -np.cos(0.7), 0.0]] * 2)
    strands = grow(field, roots, start, step=0.002, max_length=0.6)
    assert len(strands) == 2
    for s in strands:
        steps = np.linalg.norm(np.diff(s, axis=0), axis=1)
        np.testing.assert_allclose(steps, 0.002, rtol=1e-4)
        end = s[-1] - s[-2]
        assert abs(end[1]) / np.linalg.norm(end) > np.cos(np.radians(3))
        # it stops at the bottom of the box (within the trimmed steps)
        assert vol.bounds()[0][1] - 0.001 <= s[-1, 1] <= vol.bounds()[0][1] + 0.01
        assert field.inside(torch.from_numpy(s)).all()
    # the length is bounded by max_length
    short = grow(field, roots, start, step=0.002, max_length=0.05)
    assert all(len(s) <= 26 for s in short)


def test_evidence_counts_confirmed_minus_contradicted_millimetres(box):
    vol, pts, tan, field = box
    lines = cKDTree(pts)
    along = np.stack([np.full(51, 0.0005), np.linspace(0.15, 0.05, 51), np.full(51, 0.02)], 1)
    across = np.stack([np.full(11, 0.0005), np.full(11, 0.1), np.linspace(0.01, 0.012, 11)], 1)
    unseen = np.stack([np.full(51, 0.02), np.linspace(0.15, 0.05, 51), np.full(51, 0.02)], 1)
    outside = unseen + np.array([0.0, 0.3, 0.0])  # above the box
    e = evidence([along, across, unseen, outside], lines, tan)
    assert e[0] == pytest.approx(100.0, abs=1e-6)  # 10 cm on the surface, along its lines
    assert e[1] == pytest.approx(-2.0, abs=1e-6)  # 2 mm across them
    assert e[2] == 0.0  # inside, no line point near: neither
    assert e[3] == 0.0  # outside the volume, where the masks may have missed sparse hair
    assert choose([across, along], [along, across], lines, tan).tolist() == [True, False]
    # an unconfirmed grown strand (a stump) does not replace even a contradicted one
    assert choose([across], [unseen[:2]], lines, tan).tolist() == [False]
    # a fitted strand the line field does not contradict stands, even against
    # a grown one it confirms more
    assert choose([along[:11], unseen], [along, along], lines, tan).tolist() == [False] * 2
    with pytest.raises(ValueError, match=">= 2 points"):
        evidence([along[:1]], lines, tan)
    with pytest.raises(ValueError, match="fitted"):
        choose([along], [], lines, tan)


def test_regrow_equals_choose_over_every_grown_strand(box):
    """The fast path (grow only the contradicted strands) against the rule
    applied to a grown strand for every strand."""
    vol, pts, tan, field = box
    lines = cKDTree(pts)
    gen = np.random.default_rng(0)
    top = vol.bounds()[1][1]
    t = np.linspace(0, 1, 20)[None, :, None]
    roots = np.stack(
        [gen.uniform(0, 0.04, 40), np.full(40, top - 0.001), gen.uniform(0, 0.04, 40)], 1
    )
    roots[::2, 0] = 0.0005  # half of them on the surface, where the line field sees them
    ends = roots + gen.normal(0, 0.05, (40, 3)) - np.array([0.0, 0.08, 0.0])
    strands = torch.as_tensor(roots[:, None] + t * (ends - roots)[:, None], dtype=torch.float32)
    rows, new = regrow(field, strands, lines, tan, max_length=0.3)
    fitted = [s.astype(np.float64) for s in strands.numpy()]
    every = grow(field, strands[:, 0], strands[:, 3] - strands[:, 0], max_length=0.3)
    expect = np.flatnonzero(choose(fitted, every, lines, tan))
    assert 0 < len(expect) < 40  # the case is not trivial either way
    np.testing.assert_array_equal(rows, expect)
    for r, g in zip(rows, new, strict=True):
        np.testing.assert_array_equal(g, every[r])
    with pytest.raises(ValueError, match=r"\(N, L >= 4, 3\)"):
        regrow(field, strands[:, :3], lines, tan)


def test_stage_5b_keeps_a_confirmed_strand_and_replaces_a_contradicted_one(box):
    _, pts, tan, _ = box
    vol = _box_volume()
    vol.occupied[:, 45:50] = False  # a 1 cm gap across the box: growth stops there
    top, bottom = vol.bounds()[1][1], vol.bounds()[0][1]
    t = np.linspace(0, 1, 100)[:, None]
    root = np.array([0.0005, top - 0.001, 0.02])
    # along the surface's lines to the bottom: confirmed past the gap, which
    # the grown strand cannot cross
    down = root + t * np.array([0.0, bottom + 0.0015 - root[1], 0.0])
    # from the same root, down the first 3 segments, then across the lines
    bent = root + np.where(t < 0.03, t * np.array([0.0, -0.2, 0.0]),
                           np.array([0.0, -0.006, 0.0]) + (t - 0.03) * np.array([0.0, 0.0, 0.04]))  # fmt: skip
    geo = HairGeometry(pts.astype(np.float32), tan.astype(np.float32), np.ones(len(pts), np.float32),
                       np.full(len(pts), 3), np.ones(len(pts), np.float32), vol)  # fmt: skip
    groom = np.stack([down, bent]).astype(np.float32)
    out, summary = grow_strands(groom, geo, None, penetration=False)
    assert out.shape == (2, 100, 3) and out.dtype == np.float32
    np.testing.assert_array_equal(out[0], groom[0])  # confirmed: kept as it was
    assert summary == {"strands": 2, "grown": 1, "grown_fraction": 0.5, "rejected_penetrating": 0}
    grown = out[1]
    np.testing.assert_allclose(grown[0], root, atol=1e-6)
    assert np.ptp(grown[:, 2]) < 0.002 and 0.098 < grown[-1, 1] < 0.104  # stopped at the gap


def test_bad_input(box):
    vol, pts, tan, field = box
    with pytest.raises(GroomfitError, match="no line points"):
        OrientationField(vol, np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="tangents"):
        OrientationField(vol, pts, tan[:-1])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        grow(field, torch.zeros(2, 3), torch.zeros(3, 3))
    with pytest.raises(ValueError, match="step"):
        grow(field, torch.zeros(1, 3), torch.ones(1, 3), step=0.0)


def test_guides_grow_from_roots_inside_the_hair_and_roots_outside_are_bald(box):
    vol, pts, tan, _ = box
    geo = HairGeometry(pts.astype(np.float32), tan.astype(np.float32), np.ones(len(pts), np.float32),
                       np.full(len(pts), 3), np.ones(len(pts), np.float32), vol)  # fmt: skip
    top = vol.bounds()[1][1]
    roots = torch.tensor([[0.01, top - 0.001, 0.01], [0.03, top - 0.001, 0.02],
                          [0.02, top + 0.05, 0.02]])  # fmt: skip
    down = torch.tensor([[0.0, -1.0, 0.0]] * 3)
    strands, present = grow_guides(geo, roots, down)
    assert strands.shape == (3, 100, 3) and strands.dtype == torch.float32
    assert present.tolist() == [True, True, False]  # the third root is 5 cm above the hair
    torch.testing.assert_close(strands[:2, 0], roots[:2].float())
    length = (strands[:2, 1:] - strands[:2, :-1]).norm(dim=-1).sum(-1)
    assert bool(((length > 0.18) & (length < 0.21)).all())  # down the 20 cm box
    with pytest.raises(ValueError, match=r"\(T, 3\)"):
        grow_guides(geo, roots, down[:2])


def test_grown_hairstyle_is_one_more_start_when_asked():
    from prior.head import GUIDE_RES
    from prior.model import GroomPrior
    from recon.config import preset_config
    from recon.stages import grown_hairstyle, hairstyle_candidates

    prior = GroomPrior.load()
    roots, normals, _ = prior.head.scalp(GUIDE_RES).roots()
    # hair everywhere around the scalp, its line points 1 cm out, running outward
    lo, hi = roots.min(0) - 0.06, roots.max(0) + 0.06
    occupied = np.ones(tuple(np.ceil((hi - lo) / 0.004).astype(int)), dtype=bool)
    pts = (roots + 0.01 * normals).astype(np.float32)
    geo = HairGeometry(pts, normals.astype(np.float32), np.ones(len(pts), np.float32),
                       np.full(len(pts), 3), np.ones(len(pts), np.float32),
                       Volume(occupied, lo, 0.004))  # fmt: skip
    code = grown_hairstyle(prior, geo)
    assert code.shape == (1, prior.hairstyle_size) and torch.isfinite(code).all()
    cfg = preset_config("fast")
    cfg.steps.candidates, cfg.steps.bank = 2, False
    assert len(hairstyle_candidates(prior, cfg, geometry=geo)) == 3  # off by default
    cfg.steps.grown = True
    cands = hairstyle_candidates(prior, cfg, geometry=geo)
    assert len(cands) == 4 and torch.equal(cands[-1:], code)
    # no root inside the hair: no start
    far = HairGeometry(pts + 1.0, geo.tangents, geo.confidence, geo.inliers, geo.photo,
                       Volume(occupied, lo + 1.0, 0.004))  # fmt: skip
    assert grown_hairstyle(prior, far) is None
    assert len(hairstyle_candidates(prior, cfg, geometry=far)) == 3
