"""prior.strand_augment: bends keep segment lengths, scaling is capped, curls
have the asked radius, resampling is even, and a generator makes it repeatable."""

import math

import numpy as np
import pytest
import torch

from prior.groom_stats import curl_radii
from prior.strand_augment import (
    MAX_LENGTH,
    AugmentConfig,
    add_curl,
    arc_length,
    augment_strands,
    bend,
    resample_uniform,
)
from prior.synth import generate


@pytest.fixture(scope="module")
def strands():
    g = generate("shoulder_straight", 1).strands.points.double()
    return g - g[:, :1]


def test_bend_turns_segments_without_stretching_them(strands):
    gen = torch.Generator().manual_seed(0)
    out = bend(strands, torch.full((len(strands),), 0.5, dtype=strands.dtype), gen)
    seg = lambda s: (s[:, 1:] - s[:, :-1]).norm(dim=-1)  # noqa: E731
    torch.testing.assert_close(seg(out), seg(strands))
    assert (out[:, 0] == 0).all()
    assert (out[:, -1] - strands[:, -1]).norm(dim=-1).median() > 0.01  # tips really move
    zero = bend(strands, torch.zeros(len(strands), dtype=strands.dtype), gen)
    torch.testing.assert_close(zero, strands)


def test_a_curl_has_the_asked_radius(strands):
    gen = torch.Generator().manual_seed(1)
    n = len(strands)
    radius = torch.full((n,), 0.004, dtype=strands.dtype)
    pitch = torch.full((n,), 0.03, dtype=strands.dtype)
    out = resample_uniform(add_curl(strands, radius, pitch, torch.ones(n, dtype=torch.bool), gen))
    measured = np.median(curl_radii(out.numpy()))
    assert measured == pytest.approx(0.004, rel=0.25)
    assert np.median(curl_radii(strands.numpy())) < 0.001


def test_resampling_spaces_points_evenly_and_keeps_ends():
    t = torch.linspace(0, 1, 100, dtype=torch.float64) ** 2  # uneven spacing
    line = torch.stack([t, 0.5 * t, torch.zeros_like(t)], -1)[None] * 0.2
    out = resample_uniform(line)
    seg = (out[:, 1:] - out[:, :-1]).norm(dim=-1)
    assert (seg.max() - seg.min()) < 1e-9
    torch.testing.assert_close(out[:, [0, -1]], line[:, [0, -1]])


def test_augment_is_repeatable_capped_and_leaves_the_rest_alone(strands):
    cfg = AugmentConfig(scale_range=(3.0, 4.0))
    a = augment_strands(strands, cfg, torch.Generator().manual_seed(3))
    b = augment_strands(strands, cfg, torch.Generator().manual_seed(3))
    torch.testing.assert_close(a, b)
    scaled = augment_strands(strands, AugmentConfig(bend=0.0, scale=1.0, curl=0.0,
                                                    scale_range=(3.0, 4.0)))  # fmt: skip
    assert arc_length(scaled)[:, -1].max() <= MAX_LENGTH + 1e-9
    assert arc_length(scaled)[:, -1].min() >= arc_length(strands)[:, -1].min() * 3 - 1e-9
    untouched = (a == strands).all(dim=(1, 2)).double().mean()
    expected = (1 - cfg.bend) * (1 - cfg.scale) * (1 - cfg.curl)
    assert untouched == pytest.approx(expected, abs=0.1)
    off = AugmentConfig(bend=0.0, scale=0.0, curl=0.0)
    assert not off.active()
    torch.testing.assert_close(augment_strands(strands, off), strands)
    assert math.isfinite(float(a.sum()))
    with pytest.raises(ValueError, match=r"\(B, L, 3\)"):
        augment_strands(strands[0], cfg)
