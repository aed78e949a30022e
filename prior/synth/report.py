"""Contact sheets and per-category statistics of the synthetic recipes."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import cv2
import numpy as np

from prior.groom_stats import curl_radii, messiness, strand_lengths
from prior.head import GUIDE_RES, TemplateHead, template_head
from prior.preview import render_groom
from prior.synth import CATEGORIES, generate

GUIDE_DENSITY = 320  # messiness is compared at guide density (about one strand per 24x32 texel)


def contact_sheet(
    categories: Iterable[str] | None = None,
    seed: int = 0,
    roots: int = 3000,
    size: int = 220,
    progress: Callable[[str], None] | None = None,
) -> np.ndarray:
    """An RGB image: one row per category, front / side / back previews."""
    head = template_head()
    rows = []
    for name in categories or CATEGORIES:
        groom = generate(name, seed, roots=roots, head=head)
        pts = groom.strands.points.numpy()
        row = np.concatenate(
            [render_groom(pts, head, v, size=size) for v in ("front", "side", "back")], 1
        )
        cv2.putText(
            row, name, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (20, 20, 20), 1, cv2.LINE_AA
        )
        rows.append(row)
        if progress:
            progress(name)
    # two columns of categories keep the sheet readable
    half = (len(rows) + 1) // 2
    left, right = rows[:half], rows[half:]
    if len(right) < len(left):
        right.append(np.full_like(rows[0], 245))  # the previews' background
    return np.concatenate([np.concatenate(left, 0), np.concatenate(right, 0)], 1)


def strand_statistics(points: np.ndarray, seed: int = 0) -> dict[str, float]:
    """Length median/max (cm), median curl radius (mm) and messiness (mm, at
    guide density: on a random subset of :data:`GUIDE_DENSITY` strands)."""
    lengths = strand_lengths(points)
    rng = np.random.default_rng(seed)
    sub = (
        points
        if len(points) <= GUIDE_DENSITY
        else points[rng.choice(len(points), GUIDE_DENSITY, replace=False)]
    )
    return {
        "length_median_cm": float(np.median(lengths) * 100),
        "length_max_cm": float(lengths.max() * 100),
        "curl_radius_mm": float(np.median(curl_radii(points)) * 1000),
        "messiness_mm": messiness(sub) * 1000,
    }


def file_statistics(path) -> dict[str, float]:
    """:func:`strand_statistics` of a groom file (any readable format and frame)."""
    from prior.formats import read_curves
    from prior.strands import Strands

    strands = Strands.from_curves(read_curves(path))
    return strand_statistics(strands.points.numpy().astype(np.float64))


def category_statistics(
    seeds: Iterable[int] = (0, 1, 2, 3),
    roots: int = 2000,
    head: TemplateHead | None = None,
    progress: Callable[[str], None] | None = None,
    categories: Iterable[str] | None = None,
) -> dict[str, dict[str, list[float]]]:
    """Per category (default: all, ``mixed`` included), per statistic, the
    values over ``seeds``.

    Statistics: ``length_median_cm``, ``length_max_cm``, ``curl_radius_mm``
    (on ``roots`` random roots), ``messiness_mm`` (guide roots) and
    ``bald_fraction`` (bald share of the 24 x 32 scalp texels).
    """
    head = head or template_head()
    scalp = head.scalp(GUIDE_RES).mask
    out: dict[str, dict[str, list[float]]] = {}
    for name in categories or CATEGORIES:
        stats: dict[str, list[float]] = {}
        for seed in seeds:
            dense = generate(name, seed, roots=roots, head=head)
            guide = generate(name, seed, roots="guide", head=head)
            s = strand_statistics(dense.strands.points.numpy(), seed)
            s["messiness_mm"] = messiness(guide.strands.points.numpy()) * 1000
            s["bald_fraction"] = float(guide.baldness[scalp].mean())
            for k, v in s.items():
                stats.setdefault(k, []).append(v)
        out[name] = stats
        if progress:
            progress(name)
    return out


def statistics_markdown(
    stats: dict[str, dict[str, list[float]]], real: dict[str, dict] | None = None
) -> str:
    """A markdown table of :func:`category_statistics` ranges (and real grooms)."""
    cols = [
        ("length_median_cm", "length median (cm)", 1),
        ("length_max_cm", "length max (cm)", 1),
        ("curl_radius_mm", "curl radius (mm)", 1),
        ("messiness_mm", "messiness (mm)", 2),
        ("bald_fraction", "bald fraction", 2),
    ]
    lines = [
        "| category | " + " | ".join(c[1] for c in cols) + " |",
        "|---" * (len(cols) + 1) + "|",
    ]
    for name, s in stats.items():
        cells = [f"{min(s[k]):.{d}f}-{max(s[k]):.{d}f}" for k, _, d in cols]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    for name, s in (real or {}).items():
        cells = [f"{s[k]:.{d}f}" if k in s else "-" for k, _, d in cols]
        lines.append(f"| *{name}* (real) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
