"""The benchmark's Markdown tables: the method results and the prior comparison."""

from __future__ import annotations

from recon.bench.methods import POINT_SET_METHODS, prior_method

__all__ = ["results_markdown", "priors_markdown"]

_COLUMNS = (
    ("f1_2mm_20deg", "F1 2mm/20°", "{:.3f}"),
    ("f1_3mm_30deg", "F1 3mm/30°", "{:.3f}"),
    ("f1_4mm_40deg", "F1 4mm/40°", "{:.3f}"),
    ("chamfer_mm", "Chamfer mm", "{:.2f}"),
    ("seconds", "seconds", "{:.1f}"),
    ("peak_rss_mb", "peak RSS MB", "{:.0f}"),
)

_POINT_SET_COLUMNS = (
    ("points", "points", "{:.0f}"),
    ("precision_2mm_20deg", "P 2mm/20°", "{:.3f}"),
    ("precision_3mm_30deg", "P 3mm/30°", "{:.3f}"),
    ("precision_4mm_40deg", "P 4mm/40°", "{:.3f}"),
    ("covered_2mm_20deg", "covered 2mm/20°", "{:.3f}"),
    ("covered_3mm_30deg", "covered 3mm/30°", "{:.3f}"),
    ("covered_4mm_40deg", "covered 4mm/40°", "{:.3f}"),
    ("seconds", "seconds", "{:.1f}"),
    ("peak_rss_mb", "peak RSS MB", "{:.0f}"),
)

_PRIOR_COLUMNS = (
    ("f1_2mm_20deg", "F1 2mm/20°", "{:.3f}"),
    ("f1_3mm_30deg", "F1 3mm/30°", "{:.3f}"),
    ("f1_4mm_40deg", "F1 4mm/40°", "{:.3f}"),
    ("chamfer_mm", "Chamfer mm", "{:.2f}"),
    ("messiness_rel_mm", "messiness vs GT mm", "{:+.3f}"),
    ("seconds", "seconds", "{:.0f}"),
)


def results_markdown(results: dict, header: str = "") -> str:
    """The benchmark table of :func:`recon.bench.run_bench` results: per scene
    and method, then the means; the point-set methods (the line field alone)
    in a table of their own (precision, and the covered fraction of the
    visible hair surface)."""
    lines = [header.rstrip(), ""] if header else []
    grooms = _table(results, _COLUMNS, lambda m: m not in POINT_SET_METHODS)
    points = _table(results, _POINT_SET_COLUMNS, lambda m: m in POINT_SET_METHODS)
    if grooms:
        lines += grooms
    if points:
        lines += ["", "The line field alone, scored as an oriented point set "
                  "(`recon.geometry.score`):", ""] if grooms else []  # fmt: skip
        lines += points
    return "\n".join(lines) + "\n"


def _table(results: dict, columns: tuple, chosen) -> list[str]:
    """The rows of the methods ``chosen(name)`` accepts, per scene then their means
    (no lines when there are none)."""

    def cells(r: dict) -> str:
        return " | ".join(f.format(r[k]) for k, _, f in columns)

    rows = [f"| {scene} | {m} | {cells(r)} |"
            for scene, per in results["scenes"].items() for m, r in per.items() if chosen(m)]  # fmt: skip
    rows += [f"| **mean** | **{m}** | {cells(r)} |" for m, r in results["methods"].items()
             if chosen(m)]  # fmt: skip
    if not rows:
        return []
    head = " | ".join(c[1] for c in columns)
    return [f"| scene | method | {head} |", "|---|---|" + "---:|" * len(columns), *rows]


def _heldout_lines(heldout: dict) -> list[str]:
    """The table of the priors' own encode/decode errors on held-out grooms."""
    lines = ["", "## The priors on held-out recipe grooms (encode, decode)", "",
             "| prior | guide pos. err. mm | guide loc. err. mm | baldness IoU | "
             "rel. messiness mm | strand level only: rel. messiness mm | grooms |",
             "|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for p, m in heldout.items():
        only = m.get("strand_messiness_rel_mm")
        lines.append(
            f"| {p} | {m['hairstyle_pos_err_mm']:.2f} | {m['hairstyle_loc_err_mm']:.3f} | "
            f"{m['baldness_iou']:.3f} | {m['messiness_rel_mm']:+.3f} | "
            f"{'-' if only is None else f'{only:+.3f}'} | {m['grooms']} |"
        )
    return lines


def priors_markdown(results: dict, priors: list[str], header: str = "",
                    heldout: dict | None = None, figures: dict | None = None) -> str:  # fmt: skip
    """The prior comparison: mean over scenes per prior, then per scene; with
    ``heldout`` (prior -> :func:`prior.evaluate.hairstyle_metrics`) a table of the
    priors' own encode/decode errors, and ``figures`` (scene -> relative path) links."""
    lines = [header.rstrip(), ""] if header else []
    cols = " | ".join(c[1] for c in _PRIOR_COLUMNS)
    rule = "|---|" + "---:|" * len(_PRIOR_COLUMNS)

    def row(label, r):
        return f"| {label} | " + " | ".join(f.format(r[k]) for k, _, f in _PRIOR_COLUMNS) + " |"

    lines += ["## Mean over scenes", "", f"| prior | {cols} |", rule]
    for p in priors:
        m = results["methods"].get(prior_method(p))
        if m:
            lines.append(row(f"**{p}**", m))
    lines += ["", "## Per scene", "", f"| scene / prior | {cols} |", rule]
    for scene, per in results["scenes"].items():
        for p in priors:
            if prior_method(p) in per:
                lines.append(row(f"{scene} / {p}", per[prior_method(p)]))
    if heldout:
        lines += _heldout_lines(heldout)
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"- {scene}: ![{scene}]({path})" for scene, path in figures.items()]
    return "\n".join(lines) + "\n"
