"""prior.synth.report: the contact sheet, per-groom statistics and their table."""

import numpy as np
import pytest

from prior.synth import generate
from prior.synth.report import contact_sheet, statistics_markdown, strand_statistics


def test_report_helpers(head):
    img = contact_sheet(["buzz", "bob", "afro"], roots=150, size=48)
    assert img.shape == (2 * 48, 2 * 3 * 48, 3) and img.dtype == np.uint8
    assert img.std() > 5  # something was drawn
    pts = generate("bob", 0, roots=300, head=head).strands.points.numpy()
    s = strand_statistics(pts)
    assert set(s) == {"length_median_cm", "length_max_cm", "curl_radius_mm", "messiness_mm"}
    lengths = np.linalg.norm(np.diff(pts, axis=1), axis=-1).sum(1) * 100  # cm
    assert s["length_median_cm"] == pytest.approx(np.median(lengths), rel=1e-5)
    assert s["length_max_cm"] == pytest.approx(lengths.max(), rel=1e-5)
    table = statistics_markdown(
        {"bob": {k: [v, v] for k, v in s.items()} | {"bald_fraction": [0, 0]}}, {"x": s}
    )
    assert "| bob |" in table and "*x* (real)" in table
