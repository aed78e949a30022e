"""prior.strands.resample_by_spacing: ragged polylines with a bounded gap."""

from __future__ import annotations

import numpy as np
import pytest

from prior.strands import resample_by_spacing


def test_gap_bounded_ends_kept_points_on_the_curve():
    rng = np.random.default_rng(0)
    counts = np.array([2, 5, 21, 3])
    pts = np.cumsum(rng.normal(0, 0.01, (counts.sum(), 3)), axis=0)
    out, n = resample_by_spacing(pts, counts, 0.002)
    assert n.sum() == len(out) and (n >= 2).all()
    starts, new = np.r_[0, np.cumsum(counts)[:-1]], np.r_[0, np.cumsum(n)[:-1]]
    for i in range(len(counts)):
        src = pts[starts[i] : starts[i] + counts[i]]
        res = out[new[i] : new[i] + n[i]]
        assert np.allclose(res[0], src[0]) and np.allclose(res[-1], src[-1])
        gaps = np.linalg.norm(np.diff(res, axis=0), axis=1)
        assert gaps.max() <= 0.002 + 1e-12
        # every new point lies on a segment of the old polyline
        a, b = src[:-1], src[1:]
        t = np.clip(((res[:, None] - a) * (b - a)).sum(-1) / ((b - a) ** 2).sum(-1), 0, 1)
        d = np.linalg.norm(a + t[..., None] * (b - a) - res[:, None], axis=-1).min(1)
        assert d.max() < 1e-9
        length = np.linalg.norm(np.diff(src, axis=0), axis=1).sum()
        assert n[i] == max(2, int(np.ceil(length / 0.002)) + 1)


def test_zero_length_strand_and_bad_spacing():
    pts = np.zeros((3, 3))
    out, n = resample_by_spacing(pts, np.array([3]), 0.001)
    assert n.tolist() == [2] and np.allclose(out, 0)
    with pytest.raises(ValueError):
        resample_by_spacing(pts, np.array([3]), 0.0)
