"""Reconstruction metrics.

* :mod:`recon.metrics.points` -- against a ground-truth groom: point-wise
  precision, recall, F1 and Chamfer distance (:func:`scores`; the protocol of
  Neural Haircut and HairGS); :func:`oriented_scores` the same for oriented
  point sets such as the 3D line field of :mod:`recon.geometry`.
* :mod:`recon.metrics.views` -- against the capture itself: per view, the
  strands' orientation error against the measured orientation map and their
  footprint against the hair mask (:func:`view_metrics`).

The report (:mod:`recon.report`) draws these numbers; it computes none of its own.
"""

from recon.metrics.points import (
    THRESHOLDS,
    metric_keys,
    oriented_scores,
    point_tangents,
    reference_scores,
    scores,
)
from recon.metrics.views import (
    ViewComparison,
    checked_orientations,
    compare_view,
    footprint,
    footprint_radius,
    view_metrics,
)

__all__ = [
    "THRESHOLDS",
    "metric_keys",
    "oriented_scores",
    "point_tangents",
    "reference_scores",
    "scores",
    "ViewComparison",
    "checked_orientations",
    "compare_view",
    "footprint",
    "footprint_radius",
    "view_metrics",
]
