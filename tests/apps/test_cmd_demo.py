"""groomfit demo on a tiny capture: reconstructs, scores against the truth in
the template head frame, redoes a finished demo, refuses a missing capture."""

from __future__ import annotations

import json

import numpy as np

from tests.apps.conftest import FAST, cli


def test_cli_demo_reconstructs_and_scores_in_the_head_frame(capture, tmp_path, capsys,
                                                            monkeypatch):  # fmt: skip
    import apps.cmd_demo

    assert apps.cmd_demo.SCORE_POINTS == 300_000  # as README says
    # fewer query points here: three 300K-point estimates were a third of the test
    monkeypatch.setattr(apps.cmd_demo, "SCORE_POINTS", 20_000)
    out = tmp_path / "demo"
    assert cli("demo", "--capture", capture, "-o", out, "--json", *FAST) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["score_points"] == 20_000
    # the scores are those of the groom and the truth in the template frame, in mm
    from prior.formats import read_curves
    from prior.strands import resample_polylines
    from recon.align import load_head_alignment
    from recon.metrics import scores

    truth = load_head_alignment(capture / "gt" / "head_transform.json")
    grooms = []
    for path in (out / "groom.data", next((capture / "gt").glob("groom.*"))):
        c = read_curves(path)
        pts = np.asarray(resample_polylines(c.points, c.counts, 100)[0], dtype=np.float64)
        grooms.append(truth.to_template(pts))
    # the same seeded estimate (the groom has more points than it draws), rounded as reported
    expect = scores(*grooms, max_points=s["score_points"])
    assert s["scores"] == {k: round(v, 4) for k, v in expect.items()}
    assert json.loads((out / "demo.json").read_text())["scores"] == s["scores"]
    # running the demo again simply redoes it
    assert cli("demo", "--capture", capture, "-o", out, "--json", *FAST) == 0
    capsys.readouterr()
    assert cli("demo", "--capture", tmp_path / "none", "-o", out) == 2
    assert "demo capture is missing" in capsys.readouterr().err
