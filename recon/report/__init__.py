"""The visual HTML report of a reconstruction.

``report.html`` + JPEGs under ``report/``: per view the photo with the
projected strands, the orientation-error map and the mask comparison (and,
after the geometry stage, the hair volume's outline with the line field); the loss
curves (inline SVG); a turntable of the groom; the metrics tables. The numbers
come from :mod:`recon.metrics` (:func:`recon.metrics.view_metrics`), what the
strands look like in a view from :mod:`recon.strand_view`.

Modules: :mod:`recon.report.page` (:func:`write_report`, the page),
:mod:`recon.report.figures` (:func:`draw_strands` and the per-view maps),
:mod:`recon.report.line_field` (:class:`LineField`, the geometry picture),
:mod:`recon.report.turntable`, :mod:`recon.report.chart` (loss curves),
:mod:`recon.report.tables`.
"""

from recon.report.figures import draw_strands
from recon.report.line_field import LineField
from recon.report.page import (
    REPORT_MAP_STRANDS,
    REPORT_OVERLAY_STRANDS,
    REPORT_TURNTABLE_STRANDS,
    write_report,
)

__all__ = [
    "REPORT_MAP_STRANDS",
    "REPORT_OVERLAY_STRANDS",
    "REPORT_TURNTABLE_STRANDS",
    "LineField",
    "draw_strands",
    "write_report",
]
