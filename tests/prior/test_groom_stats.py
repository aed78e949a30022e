"""prior.groom_stats: curl radii of helices, no curl or messiness on straight strands."""

import numpy as np
import pytest

from prior.groom_stats import curl_radii, messiness, strand_lengths
from prior.strands import resample_polylines


def _helix(r, pitch, length):
    t = np.linspace(0, length, 4000)
    pts = np.stack([r * np.cos(2 * np.pi * t / pitch), -t, r * np.sin(2 * np.pi * t / pitch)], -1)
    return resample_polylines(pts, np.array([4000]), 100)[0]


@pytest.mark.parametrize(
    "r, pitch, length", [(0.004, 0.008, 0.12), (0.005, 0.01, 0.06), (0.012, 0.04, 0.4)]
)
def test_curl_radius_of_helices(r, pitch, length):
    assert curl_radii(_helix(r, pitch, length))[0] == pytest.approx(r, rel=0.12)


def test_straight_strands_have_no_curl_and_no_messiness():
    pts = np.zeros((10, 100, 3))
    pts[..., 1] = -np.linspace(0, 0.3, 100)
    pts[:, :, 0] += np.arange(10)[:, None] * 0.01
    assert curl_radii(pts).max() < 1e-9
    assert messiness(pts) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(strand_lengths(pts), 0.3)
    noisy = pts + np.random.default_rng(0).normal(0, 1e-3, pts.shape)
    assert messiness(noisy) > 1e-3
