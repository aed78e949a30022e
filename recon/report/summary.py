"""What a person reads first in the report: the result in words and units,
and which views agree worst with the groom.

:func:`summary_html` says how many strands, how long, the median orientation
error and mean mask IoU over the views, and the F1 when a ground truth was
scored; :func:`worst_views` flags the views that stand out from the others
(:data:`WORSE_IOU` below the median mask IoU or :data:`WORSE_DEG` above the
median orientation error), worst first. The raw numbers stay in
``metrics.json``.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["WORSE_DEG", "WORSE_IOU", "summary_html", "worst_views"]

WORSE_IOU = 0.1
"""A view this far below the median mask IoU is flagged."""
WORSE_DEG = 5.0
"""A view this many degrees above the median orientation error is flagged."""


def _finite(rows: Sequence[Mapping], key: str) -> np.ndarray:
    values = [r.get(key) for r in rows]
    return np.array([v for v in values if isinstance(v, (int, float)) and math.isfinite(v)], float)


def worst_views(rows: Sequence[Mapping], most: int = 3) -> list[tuple[str, str]]:
    """``[(view, why)]`` of at most ``most`` flagged views of the per-view rows
    (:func:`recon.metrics.view_metrics`), worst first."""
    iou, err = _finite(rows, "mask_iou"), _finite(rows, "orientation_error_deg")
    if len(rows) < 3:  # nothing to stand out from
        return []
    mid_iou = float(np.median(iou)) if len(iou) else math.nan
    mid_err = float(np.median(err)) if len(err) else math.nan
    flagged = []
    for r in rows:
        why, badness = [], 0.0
        i, e = r.get("mask_iou"), r.get("orientation_error_deg")
        if isinstance(i, (int, float)) and math.isfinite(i) and i < mid_iou - WORSE_IOU:
            why.append(f"mask IoU {i:.2f} (median {mid_iou:.2f})")
            badness += (mid_iou - i) / WORSE_IOU
        if isinstance(e, (int, float)) and math.isfinite(e) and e > mid_err + WORSE_DEG:
            why.append(f"orientation error {e:.1f}° (median {mid_err:.1f}°)")
            badness += (e - mid_err) / WORSE_DEG
        if why:
            flagged.append((badness, str(r.get("view")), ", ".join(why)))
    flagged.sort(key=lambda f: -f[0])
    return [(view, why) for _, view, why in flagged[:most]]


def _number(metrics: Mapping, key: str):
    v = metrics.get(key)
    return v if isinstance(v, (int, float)) and math.isfinite(v) else None


def summary_html(metrics: Mapping, rows: Sequence[Mapping]) -> str:
    """One paragraph (HTML) of the reconstruction in words and units."""
    parts = []
    strands, guides, seconds = (_number(metrics, k) for k in ("strands", "guides", "seconds"))
    if strands is not None:
        what = f"{int(strands):,} strands" + (f" from {int(guides):,} guides" if guides else "")
        parts.append(what + (f" in {seconds:.0f} s" if seconds is not None else ""))
    elif seconds is not None:
        parts.append(f"{seconds:.0f} s")
    err, iou = _finite(rows, "orientation_error_deg"), _finite(rows, "mask_iou")
    if len(err):
        parts.append(f"median orientation error {np.median(err):.1f}° over {len(err)} views")
    if len(iou):
        parts.append(f"mean mask IoU {iou.mean():.2f}")
    scores = metrics.get("scores")
    if isinstance(scores, Mapping) and _number(scores, "f1_3mm_30deg") is not None:
        parts.append(f"F1 {scores['f1_3mm_30deg']:.3f} at 3 mm / 30° against the ground truth "
                     f"(Chamfer {scores.get('chamfer_mm', math.nan):.2f} mm)")  # fmt: skip
    warn = metrics.get("warnings") or []
    text = "; ".join(parts) + "." if parts else "No summary numbers."
    if warn:
        text += " Warnings: " + "; ".join(str(w) for w in warn) + "."
    return f'<p class="summary">{html.escape(text)}</p>'
