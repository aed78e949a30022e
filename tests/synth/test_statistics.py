import numpy as np
import pytest

from prior.groom_stats import curl_radii, messiness, strand_lengths
from prior.strands import resample_polylines
from prior.synth import generate
from prior.synth.report import contact_sheet, statistics_markdown, strand_statistics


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


def test_report_helpers(head):
    img = contact_sheet(["buzz", "bob", "afro"], roots=150, size=48)
    assert img.shape == (2 * 48, 2 * 3 * 48, 3) and img.dtype == np.uint8
    assert img.std() > 5  # something was drawn
    s = strand_statistics(generate("bob", 0, roots=300, head=head).strands.points.numpy())
    assert set(s) == {"length_median_cm", "length_max_cm", "curl_radius_mm", "messiness_mm"}
    table = statistics_markdown(
        {"bob": {k: [v, v] for k, v in s.items()} | {"bald_fraction": [0, 0]}}, {"x": s}
    )
    assert "| bob |" in table and "*x* (real)" in table


def test_shoulder_wavy_has_the_real_harolongo_grooms_waves(head):
    # harolongo.data: median length 23.4 cm, curl radius 3.9 mm, 4 turns per strand
    for seed in (0, 1):
        pts = generate("shoulder_wavy", seed, roots=400, head=head).strands.points.numpy()
        length = np.median(strand_lengths(pts))
        r = np.median(curl_radii(pts)) * 1000
        assert 0.19 <= length <= 0.32 and 2.5 <= r <= 5.5, (
            f"seed {seed}: {length:.3f} m, {r:.1f} mm"
        )
