"""The report's tables, as HTML: the summary metrics and the per-view rows."""

from __future__ import annotations

import html
import json
import math
import numbers
from collections.abc import Mapping, Sequence

import numpy as np
import torch

__all__ = ["fmt_cell", "metrics_html", "views_table"]

_VIEW_COLUMNS = {
    "view": "view",
    "orientation_error_deg": "orientation error (°)",
    "orientation_pixels": "compared px",
    "mask_iou": "mask IoU",
    "coverage": "coverage",
    "precision": "precision",
}


def _is_missing(v) -> bool:
    return v is None or (isinstance(v, numbers.Real) and not math.isfinite(float(v)))


def fmt_cell(v) -> str:
    """A table cell: numbers with 4 significant digits, '–' for None / NaN."""
    if isinstance(v, torch.Tensor):
        v = v.detach().cpu().numpy()
    if isinstance(v, np.ndarray | np.generic):
        v = v.tolist()  # plain Python numbers and lists
    if _is_missing(v):
        return "–"
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        f = float(v)
        if f == 0:
            return "0"
        return f"{f:.3g}" if abs(f) >= 1e6 or abs(f) < 1e-3 else f"{f:.4g}"
    if isinstance(v, Sequence) and not isinstance(v, str) and len(v) <= 12:
        if all(isinstance(x, numbers.Number) or x is None for x in v):
            return ", ".join(fmt_cell(x) for x in v)
    if isinstance(v, str):
        return html.escape(v)
    text = json.dumps(v, default=str)
    return html.escape(text if len(text) <= 200 else text[:197] + "...")


def _flatten(prefix: str, d: Mapping) -> list[tuple[str, object]]:
    rows = []
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            rows += _flatten(key, v)
        else:
            rows.append((key, v))
    return rows


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], cls: str = "") -> str:
    head = "".join(f"<th>{h}</th>" for h in header)
    body = "\n".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    c = f' class="{cls}"' if cls else ""
    return f"<table{c}><thead><tr>{head}</tr></thead><tbody>\n{body}\n</tbody></table>"


def metrics_html(metrics: Mapping) -> str:
    """Top-level scalars as one key/value table, dicts of dicts (e.g. stages)
    as a table each, other nested dicts flattened with dotted keys."""
    scalars, tables = [], []
    for key, value in metrics.items():
        if key == "views":
            continue
        if (
            isinstance(value, Mapping)
            and value
            and all(isinstance(x, Mapping) for x in value.values())
        ):
            cols: list[str] = []
            for inner in value.values():
                cols += [c for c in inner if c not in cols]
            rows = []
            for name, inner in value.items():
                flat = dict(_flatten("", inner))
                rows.append([html.escape(str(name))] + [fmt_cell(flat.get(c)) for c in cols])
            cols_flat = [html.escape(str(c)) for c in cols]
            tables.append(f"<h3>{html.escape(str(key))}</h3>"
                          + _table([html.escape(str(key))] + cols_flat, rows))  # fmt: skip
        elif isinstance(value, Mapping):
            scalars += _flatten(str(key), value)
        else:
            scalars.append((str(key), value))
    out = []
    if scalars:
        out.append(_table(["metric", "value"], [[html.escape(k), fmt_cell(v)] for k, v in scalars]))
    return "\n".join(out + tables)


def views_table(rows: Sequence[Mapping]) -> str:
    cols: list[str] = ["view"]
    for r in rows:
        cols += [c for c in r if c not in cols]
    body = [[fmt_cell(r.get(c)) for c in cols] for r in rows]
    median = ["<b>median</b>"]
    for c in cols[1:]:
        vals = [r.get(c) for r in rows]
        nums = [float(v) for v in vals if isinstance(v, numbers.Real) and not _is_missing(v)
                and not isinstance(v, bool)]  # fmt: skip
        median.append(f"<b>{fmt_cell(float(np.median(nums)))}</b>" if nums else "–")
    header = [html.escape(_VIEW_COLUMNS.get(c, c)) for c in cols]
    return _table(header, body + ([median] if len(rows) > 1 else []), cls="views")
