import numpy as np
import pytest
import torch

from prior.strands import Curves, Strands, catmull_rom_polylines, resample_polylines
from tests.conftest import random_curves


def _reference_resample(poly: np.ndarray, n: int) -> np.ndarray:
    """Obviously-correct per-polyline arc-length resampling."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] == 0:
        return np.repeat(poly[:1], n, axis=0)
    t = np.linspace(0, arc[-1], n)
    return np.stack([np.interp(t, arc, poly[:, k]) for k in range(3)], axis=1)


def test_resample_matches_reference_on_ragged_curves():
    c = random_curves(np.random.default_rng(0), n=30)
    out, _ = resample_polylines(c.points, c.counts, 100)
    assert out.shape == (30, 100, 3)
    for i in range(len(c)):
        ref = _reference_resample(c.curve(i).astype(np.float64), 100)
        np.testing.assert_allclose(out[i], ref, atol=1e-9)


def test_resample_is_uniform_in_arc_length_and_keeps_ends():
    c = random_curves(np.random.default_rng(1), n=10)
    out, _ = resample_polylines(c.points, c.counts, 100)
    seg = np.linalg.norm(np.diff(out, axis=1), axis=-1)
    # on a polyline, chords of equal arc length are equal except across corners
    total = np.array([np.linalg.norm(np.diff(c.curve(i), axis=0), axis=1).sum() for i in range(10)])
    np.testing.assert_allclose(seg.sum(axis=1), total, rtol=0.05)
    for i in range(10):
        np.testing.assert_array_equal(out[i, 0], c.curve(i)[0].astype(np.float64))
        np.testing.assert_array_equal(out[i, -1], c.curve(i)[-1].astype(np.float64))


def test_resample_degenerate_curves():
    pts = np.array([[0, 0, 0], [1, 1, 1], [1, 1, 1], [2, 0, 0], [2, 0, 0], [2, 0, 1]], float)
    out, _ = resample_polylines(pts, np.array([1, 2, 3]), 5)
    np.testing.assert_array_equal(out[0], np.zeros((5, 3)))  # single vertex
    np.testing.assert_array_equal(out[1], np.ones((5, 3)))  # zero length
    np.testing.assert_allclose(out[2, :, 2], np.linspace(0, 1, 5))


def test_resample_values_follow_arc_length():
    pts = np.array([[0, 0, 0], [1, 0, 0], [3, 0, 0]], float)
    _, vals = resample_polylines(pts, np.array([3]), 4, values=np.array([0.0, 1.0, 3.0]))
    np.testing.assert_allclose(vals[0], [0, 1, 2, 3])


@pytest.mark.parametrize("bad", [np.array([0, 6]), np.array([2, 2])])
def test_resample_rejects_bad_counts(bad):
    with pytest.raises(ValueError):
        resample_polylines(np.zeros((6, 3)), bad, 10)


def test_strands_container_ops():
    rng = np.random.default_rng(2)
    c = random_curves(rng, n=12)
    s = Strands.from_curves(c)
    assert s.points.shape == (12, 100, 3) and s.points.dtype == torch.float32
    assert s.root_uv.shape == (12, 2) and s.widths.shape == (12, 100)
    np.testing.assert_allclose(s.roots.numpy(), c.points[c.offsets[:-1]], atol=1e-7)
    assert len(s[3]) == 1 and len(s[2:5]) == 3 and len(s[-1]) == 1
    mask = torch.zeros(12, dtype=torch.bool)
    mask[[1, 4]] = True
    assert torch.equal(s[mask].points, s.points[[1, 4]])
    both = Strands.cat([s, s[:2]])
    assert len(both) == 14 and both.widths.shape == (14, 100)
    d = s.to(dtype=torch.float64)
    assert d.points.dtype == torch.float64 and d.widths.dtype == torch.float64
    lengths = s.lengths()
    assert lengths.shape == (12,) and (lengths > 0).all()
    r = s.resample(30)
    assert r.points.shape == (12, 30, 3) and r.widths.shape == (12, 30)
    assert (r.lengths() <= lengths + 1e-6).all()  # chords never exceed the arc
    # a polyline with equal chords (a circle sampled evenly) resamples to itself
    ang = torch.linspace(0, 3.0, 100)
    arc = Strands(torch.stack([torch.cos(ang), torch.sin(ang), 0 * ang], -1)[None] * 0.1)
    torch.testing.assert_close(arc.resample(100).points, arc.points, atol=1e-6, rtol=0)


def test_strands_from_uniform_curves_without_resampling():
    c = random_curves(np.random.default_rng(3), ragged=False)
    s = Strands.from_curves(c, num_points=None)
    np.testing.assert_array_equal(s.points.reshape(-1, 3).numpy(), c.points)
    back = s.to_curves(guide=True)
    np.testing.assert_array_equal(back.points, c.points)
    assert back.guide.all() and (back.counts == 25).all()


def test_strands_validation():
    with pytest.raises(ValueError):
        Strands(torch.zeros(4, 100, 2))
    with pytest.raises(ValueError):
        Strands(torch.zeros(4, 100, 3), root_uv=torch.zeros(3, 2))
    with pytest.raises(ValueError):
        Curves(np.zeros((5, 3)), np.array([2, 2]))
    with pytest.raises(ValueError):
        Curves(np.zeros((4, 3)), np.array([2, 2]), widths=np.zeros(3))
    with pytest.raises(ValueError):
        Strands.cat([Strands(torch.zeros(1, 10, 3)), Strands(torch.zeros(1, 11, 3))])


def test_curves_cat_and_transform():
    rng = np.random.default_rng(4)
    a, b = random_curves(rng, 3), random_curves(rng, 4, extras=False)
    ab = Curves.cat([a, b])
    assert len(ab) == 7 and ab.widths is None and len(ab.points) == len(a.points) + len(b.points)
    t = a.transformed(100.0, (1, 2, 3))
    np.testing.assert_allclose(t.points, a.points * 100 + [1, 2, 3], rtol=1e-6)
    np.testing.assert_allclose(t.widths, a.widths * 100, rtol=1e-6)


def _helix(n: int, turns: float = 4.0, radius: float = 0.004, length: float = 0.2):
    t = np.linspace(0.0, 1.0, n)
    a = 2 * np.pi * turns * t
    return np.stack([radius * np.cos(a), -length * t, radius * np.sin(a)], -1)


def test_catmull_rom_passes_through_the_vertices_and_follows_a_helix_better_than_lines():
    coarse = _helix(21)  # five vertices per turn, like the real harolongo groom
    pts, counts, _ = catmull_rom_polylines(coarse, np.array([21]), samples_per_segment=8)
    assert counts.tolist() == [161] and len(pts) == 161
    np.testing.assert_allclose(pts[::8], coarse, atol=1e-12)

    def radial_error(p):  # mean distance from the helix's cylinder, metres
        return np.abs(np.hypot(p[:, 0], p[:, 2]) - 0.004).mean()

    linear = resample_polylines(coarse, np.array([21]), 161)[0][0]
    assert radial_error(pts) < 0.3 * radial_error(linear)  # 0.13 mm against 0.49 mm
    smooth = Strands.from_curves(Curves(coarse, [21]), smooth=True).points[0].double().numpy()
    np.testing.assert_allclose(smooth[[0, -1]], coarse[[0, -1]], atol=1e-6)
    assert radial_error(smooth) < 0.5 * radial_error(linear)


def test_catmull_rom_on_ragged_short_and_repeated_vertices():
    a, b = _helix(7), np.array([[0, 0, 0], [0, -0.01, 0.0]])
    c = np.array([[0, 0, 0], [0, 0, 0], [0, -0.01, 0], [0, -0.02, 0.001]])  # a repeated vertex
    pts, counts, widths = catmull_rom_polylines(
        np.concatenate([a, b, c]), np.array([7, 2, 4]), 4, values=np.arange(13.0)
    )
    assert counts.tolist() == [25, 2, 13] and np.isfinite(pts).all()
    np.testing.assert_allclose(pts[25:27], b)  # two vertices: the segment itself
    np.testing.assert_allclose(widths[:25:4], np.arange(7.0))  # values interpolate linearly
    np.testing.assert_allclose(widths[1], 0.25)
    # a straight polyline stays on its line
    line = np.linspace([0, 0, 0], [0, -0.3, 0], 5)
    straight = catmull_rom_polylines(line, np.array([5]), 5)[0]
    np.testing.assert_allclose(straight[:, [0, 2]], 0.0, atol=1e-12)
    assert np.all(np.diff(straight[:, 1]) < 0)


@pytest.mark.parametrize("counts, samples", [([3], 0), ([2], 4), ([0, 4], 4)])
def test_catmull_rom_rejects_bad_input(counts, samples):
    with pytest.raises(ValueError):
        catmull_rom_polylines(np.zeros((4, 3)), np.array(counts), samples)
