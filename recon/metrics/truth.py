"""A run's scores against its capture's ground truth (``gt/``), as
``groomfit demo`` and ``groomfit batch`` report them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["SCORE_POINTS", "has_truth", "truth_scores"]

SCORE_POINTS = 300_000  # per direction, as `groomfit bench --max-points`: 29 s instead of 86


def has_truth(capture: Path) -> bool:
    """Whether ``capture`` has a ground truth to score against (``gt/groom.*``
    and ``gt/head_transform.json``)."""
    capture = Path(capture)
    return (
        any((capture / "gt").glob("groom.*")) and (capture / "gt" / "head_transform.json").is_file()
    )


def truth_scores(
    capture: Path, groom: Path, frame: str, max_points: int | None = SCORE_POINTS
) -> dict:
    """``{"scores": ..., "score_points": ...}`` of the groom file ``groom``
    (a run's, in its export ``frame``) against the capture's ground truth,
    both resampled to 100 points per strand (as ``groomfit eval recon``) and
    taken to the template head frame with the true head transform, so the
    thresholds are in millimetres (the capture's own frame is scaled); ``{}``
    without a truth. With ``max_points``, an unbiased, seeded estimate from
    that many query points per direction (``groomfit eval recon`` gives the
    exact scores)."""
    from prior.formats import read_curves
    from prior.strands import resample_polylines
    from recon.align import load_head_alignment
    from recon.metrics.points import scores

    capture, groom = Path(capture), Path(groom)
    if not has_truth(capture):
        return {}
    gt_file = sorted((capture / "gt").glob("groom.*"))[0]
    alignment = load_head_alignment(capture / "gt" / "head_transform.json")
    grooms = []
    for path, in_frame in ((groom, frame), (gt_file, "capture")):
        c = read_curves(path)
        pts = np.asarray(resample_polylines(c.points, c.counts, 100)[0], dtype=np.float64)
        if in_frame == "head":  # the estimated head frame: back to the capture first
            pts = load_head_alignment(groom.parent / "head_transform.json").to_capture(pts)
        grooms.append(alignment.to_template(pts))
    s = scores(*grooms, max_points=max_points)
    return {"scores": {k: round(v, 4) for k, v in s.items()}, "score_points": max_points}
