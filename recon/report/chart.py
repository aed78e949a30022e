"""The report's loss-curve chart: inline SVG, no plotting library.

The stages' per-iteration total losses are drawn one after another along the
iteration axis (a dashed line between stages), on a log scale when every value
is positive and they span more than a decade.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["loss_svg"]

_STAGE_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2")
_LEFT, _RIGHT, _TOP, _BOTTOM = 72, 16, 14, 44  # plot margins, pixels


def _nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    span = hi - lo
    if span <= 0:
        return [lo]
    raw = span / count
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def _tick_label(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    return f"{v:.0e}" if a >= 1e4 or a < 1e-2 else f"{v:.4g}"


def _stages(history: Mapping[str, Sequence[float]]) -> list[tuple[str, np.ndarray]]:
    """``(name, (n,) float64 losses)`` per stage; None becomes NaN."""
    stages = []
    for name, values in history.items():
        if isinstance(values, torch.Tensor):
            values = values.detach().cpu().numpy()
        if not isinstance(values, np.ndarray):
            values = [np.nan if x is None else x for x in values]
        v = np.asarray(values, dtype=np.float64)
        if v.ndim != 1:
            raise ValueError(f"history[{name!r}] must be a list of numbers, got shape {v.shape}")
        stages.append((str(name), v))
    return stages


@dataclass
class _Axes:
    """Data -> SVG coordinates: iterations ``0 .. total - 1`` across, ``y``
    (log10 of the loss on a log scale) from ``ylo`` to ``yhi`` up."""

    width: int
    height: int
    total: int
    ylo: float
    yhi: float
    log: bool

    @property
    def pw(self) -> int:
        return self.width - _LEFT - _RIGHT

    @property
    def ph(self) -> int:
        return self.height - _TOP - _BOTTOM

    def fy(self, v):
        return np.log10(v) if self.log else v

    def sx(self, i):
        return _LEFT + self.pw * i / (self.total - 1)

    def sy(self, y):
        return _TOP + self.ph * (1 - (y - self.ylo) / (self.yhi - self.ylo))


def _axes(stages, width: int, height: int) -> _Axes | None:
    finite = [v[np.isfinite(v)] for _, v in stages]
    allv = np.concatenate(finite) if finite else np.zeros(0)
    if allv.size == 0:
        return None
    log = bool((allv > 0).all() and allv.max() > 10 * allv.min())
    y = np.log10(allv) if log else allv
    ylo, yhi = float(y.min()), float(y.max())
    if log:
        ylo, yhi = math.floor(ylo), math.ceil(yhi)
    elif yhi - ylo < 1e-12 * max(1.0, abs(yhi)):
        ylo, yhi = ylo - 0.5 * max(abs(ylo), 1.0), yhi + 0.5 * max(abs(yhi), 1.0)
    else:
        pad = 0.05 * (yhi - ylo)
        ylo, yhi = ylo - pad, yhi + pad
    total = max(sum(len(v) for _, v in stages), 2)
    return _Axes(width, height, total, ylo, yhi, log)


def _frame(ax: _Axes) -> list[str]:
    """The plot area, grid lines, tick labels and axis titles."""
    left, top, pw, ph = _LEFT, _TOP, ax.pw, ax.ph
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{ax.width}" height="{ax.height}" '
        f'viewBox="0 0 {ax.width} {ax.height}" class="loss" font-family="sans-serif" '
        'font-size="11">',
        f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="#fff" stroke="#999"/>',
    ]
    if ax.log:
        ticks = [float(k) for k in range(int(ax.ylo), int(ax.yhi) + 1)]
    else:
        ticks = _nice_ticks(ax.ylo, ax.yhi)
    for t in ticks:
        y = ax.sy(t)
        label = f"1e{int(t)}" if ax.log else _tick_label(t)
        parts.append(f'<line x1="{left}" x2="{left + pw}" y1="{y:.1f}" y2="{y:.1f}" '
                     'stroke="#e4e4e4"/>')  # fmt: skip
        parts.append(f'<text x="{left - 5}" y="{y + 4:.1f}" text-anchor="end">{label}</text>')
    for t in _nice_ticks(0, ax.total - 1, 6):
        x = ax.sx(t)
        parts.append(f'<text x="{x:.1f}" y="{top + ph + 15}" text-anchor="middle">{int(t)}</text>')
    parts.append(f'<text x="{left + pw / 2}" y="{ax.height - 6}" text-anchor="middle">'
                 "iteration (stages in order)</text>")  # fmt: skip
    ylabel = "total loss" + (" (log scale)" if ax.log else "")
    parts.append(f'<text transform="translate(14 {top + ph / 2}) rotate(-90)" '
                 f'text-anchor="middle">{ylabel}</text>')  # fmt: skip
    return parts


def _curves(ax: _Axes, stages) -> list[str]:
    """One polyline (a dot for a single value) and a legend entry per stage."""
    left, top, pw, ph = _LEFT, _TOP, ax.pw, ax.ph
    parts = []
    offset = 0
    legend_y = top + 14
    for k, (name, v) in enumerate(stages):
        colour = _STAGE_COLOURS[k % len(_STAGE_COLOURS)]
        if offset > 0:
            x = ax.sx(offset - 0.5)
            parts.append(f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{top}" y2="{top + ph}" '
                         'stroke="#bbb" stroke-dasharray="4 3"/>')  # fmt: skip
        idx = np.arange(len(v))
        ok = np.isfinite(v) & ((v > 0) if ax.log else True)
        idx = idx[ok]
        if len(idx) > 1500:  # plenty for 720 px
            idx = np.unique(np.concatenate([idx[:: len(idx) // 1000 + 1], idx[-1:]]))
        coords = " ".join(f"{ax.sx(offset + i):.1f},{ax.sy(ax.fy(v[i])):.1f}" for i in idx)
        if len(idx):
            parts.append(f'<polyline fill="none" stroke="{colour}" stroke-width="1.5" '
                         f'points="{coords}"><title>{html.escape(name)}</title></polyline>')  # fmt: skip
            if len(idx) == 1:
                x, y = coords.split(",")
                parts.append(f'<circle cx="{x}" cy="{y}" r="2.5" fill="{colour}"/>')
        label = f"{html.escape(name)} ({len(v)} it.)"
        parts.append(f'<rect x="{left + pw - 150}" y="{legend_y - 8}" width="10" height="10" '
                     f'fill="{colour}"/>')  # fmt: skip
        parts.append(f'<text x="{left + pw - 135}" y="{legend_y + 1}">{label}</text>')
        legend_y += 15
        offset += len(v)
    return parts


def loss_svg(
    history: Mapping[str, Sequence[float]], width: int = 720, height: int = 300
) -> str | None:
    """Inline SVG (``width`` x ``height`` px) of the loss curves ``history``
    (stage name -> per-iteration total loss; None / NaN are skipped), or None
    when there is nothing to plot."""
    stages = _stages(history)
    ax = _axes(stages, width, height)
    if ax is None:
        return None
    return "\n".join(_frame(ax) + _curves(ax, stages) + ["</svg>"])
