"""The report page: ``report.html`` and its JPEGs, written atomically.

It leads with what a capture artist looks at first: the result in words
(:mod:`recon.report.summary`), then the views, the worst flagged; then the
3D view (``report/scene.html``, one offline page of the groom, head and
cameras, :func:`recon.viewer.scene_html`), the plots, and the raw numbers
folded away (they are all in ``metrics.json``).

Per view the photo with the projected strands, the orientation-error map and
the mask comparison (:mod:`recon.report.figures`, numbers from
:func:`recon.metrics.compare_view` at the report's size), and when the
geometry stage ran, the hair volume's outline and the line field
(:mod:`recon.report.line_field`); the loss curves
(:mod:`recon.report.chart`); a turntable (:mod:`recon.report.turntable`); the
metrics tables (:mod:`recon.report.tables`).

The z-buffer of the maps dominates the cost and grows with the strands'
projected length, so the page works on seeded random subsets
(:data:`REPORT_MAP_STRANDS`, :data:`REPORT_OVERLAY_STRANDS`,
:data:`REPORT_TURNTABLE_STRANDS`) at the report's image size. Images are
resized with OpenCV (``INTER_AREA`` for photos and masks, exact nearest for
the orientation maps): kornia's ``area`` mode is adaptive average pooling, not
``INTER_AREA``'s fractional pixel coverage, and would replace a library call,
not code written here.
"""

from __future__ import annotations

import html
import numbers
import os
import re
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from urllib.parse import quote

import cv2
import numpy as np

from recon.capture import View
from recon.metrics.views import checked_orientations, compare_view
from recon.orientation import CONFIDENT
from recon.report.chart import loss_svg
from recon.report.figures import (
    MASK_ONLY_RGB,
    STRANDS_AND_MASK_RGB,
    STRANDS_ONLY_RGB,
    UNMEASURED_RGB,
    colormap,
    draw_strands,
    error_image,
    mask_image,
)
from recon.report.line_field import HULL_RGB, LINES_RGB, LineField, line_field_image
from recon.report.summary import summary_html, worst_views
from recon.report.tables import fmt_cell, metrics_html, views_table
from recon.report.turntable import turntable
from recon.strand_view import (
    as_strand_array,
    project_strands,
    strand_orientation_image,
    strand_subset,
)

__all__ = [
    "REPORT_MAP_STRANDS",
    "REPORT_OVERLAY_STRANDS",
    "REPORT_TURNTABLE_STRANDS",
    "write_report",
]

REPORT_MAP_STRANDS = 8000
"""Strands (a seeded random subset) behind the report's error and mask maps."""
REPORT_OVERLAY_STRANDS = 3000
"""Strands drawn over each photo in the report."""
REPORT_TURNTABLE_STRANDS = 12000
"""Strands drawn in each turntable frame."""

_JPEG_QUALITY = 85

_CSS = """
body { font-family: sans-serif; margin: 24px; color: #222; background: #fafafa; }
h1 { margin-bottom: 4px; } h2 { margin-top: 32px; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 8px 0 16px; font-size: 13px; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: right; }
th { background: #eee; } td:first-child, th:first-child { text-align: left; }
.view { display: inline-block; margin: 0 12px 18px 0; vertical-align: top; }
.view img, .turntable img { display: inline-block; margin-right: 4px; }
.caption { font-size: 13px; margin: 2px 0 4px; }
.legend { font-size: 13px; margin: 6px 0; }
.swatch { display: inline-block; width: 12px; height: 12px; margin: 0 4px 0 12px;
          vertical-align: middle; }
.bar { display: inline-block; width: 180px; height: 12px; vertical-align: middle;
       margin: 0 6px; }
.note { color: #666; font-size: 13px; }
.summary { font-size: 15px; max-width: 60em; }
.worst .caption { color: #b00; }
iframe.scene { width: 100%; max-width: 960px; height: 600px; border: 1px solid #ccc; }
details { margin: 8px 0; } summary { cursor: pointer; }
"""


def _report_size(h: int, w: int, max_size: int) -> tuple[int, int]:
    s = min(1.0, max_size / max(h, w))
    return max(1, round(h * s)), max(1, round(w * s))


def _nearest(a: np.ndarray, h: int, w: int) -> np.ndarray:
    if a.shape == (h, w):
        return a
    return cv2.resize(a, (w, h), interpolation=cv2.INTER_NEAREST_EXACT)


def _write_jpeg(path: Path, rgb: np.ndarray) -> None:
    ok = cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]),
                     [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY])  # fmt: skip
    if not ok:
        raise OSError(f"cannot write {path}")


def _safe_name(stem: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", stem)[:80] or "view"


def _img(rel: str, alt: str, h: int, w: int) -> str:
    return (f'<img src="{quote(rel)}" alt="{html.escape(alt)}" width="{w}" height="{h}" '
            'loading="lazy">')  # fmt: skip


def _gradient_css() -> str:
    stops = colormap(np.linspace(0, 1, 7))
    return ", ".join(f"rgb({r},{g},{b})" for r, g, b in stops)


def _html_page(title, summary, metrics_block, views_block, svg, frames, view_blocks,
               lines: bool = False, words: str = "", scene: bool = False) -> str:  # fmt: skip
    swatch = '<span class="swatch" style="background: rgb({},{},{})"></span>'
    legend = (
        '<div class="legend">orientation error: 0°<span class="bar" style="background: '
        f'linear-gradient(to right, {_gradient_css()})"></span>90°'
        + swatch.format(*UNMEASURED_RGB) + "in the mask, not compared"
        + " &nbsp; mask: " + swatch.format(*STRANDS_AND_MASK_RGB) + "strands and mask"
        + swatch.format(*STRANDS_ONLY_RGB) + "strands only"
        + swatch.format(*MASK_ONLY_RGB) + "mask only"
        + (" &nbsp; geometry: " + swatch.format(*HULL_RGB) + "hair volume outline"
           + swatch.format(*LINES_RGB) + "line field" if lines else "")
        + "</div>"
    )  # fmt: skip
    explain = (" With the geometry stage, the fourth picture shows the outline of the hair "
               "volume carved from the masks and the 3D line field's points this view could "
               "have found, each along its tangent." if lines else "")  # fmt: skip
    curves = svg if svg else '<p class="note">no loss history</p>'
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{html.escape(title)}</title>
<style>{_CSS}</style>
</head>
<body>
<h1>{html.escape(title)}</h1>
{words}
<p class="note">{summary}</p>
<h2>Views</h2>
<p class="note">Each view: the photo with the projected strands; the strands' orientation
against the measured orientation map; the strands' footprint against the hair mask.{explain}
Views that agree much worse than the others are marked &#9888; and come first.</p>
{legend}
{view_blocks or '<p class="note">no views</p>'}
<h2>3D view</h2>
{_SCENE if scene else '<p class="note">no 3D view</p>'}
<h2>Loss curves</h2>
{curves}
<h2>Turntable</h2>
<div class="turntable">{frames or '<p class="note">no turntable</p>'}</div>
<h2>Per view</h2>
{views_block or '<p class="note">no per-view metrics</p>'}
<h2>All numbers</h2>
<details><summary>every entry of metrics.json as a table</summary>
{metrics_block or '<p class="note">no summary metrics</p>'}
</details>
</body>
</html>
"""


_SCENE = (
    '<p class="note">The groom (a subset), the head and the cameras; drag to turn, scroll to '
    'zoom. <a href="report/scene.html">Open it alone</a>; <code>groomfit view</code> on the '
    "run folder shows every layer.</p>"
    '<iframe class="scene" src="report/scene.html" title="3D view"></iframe>'
)


def _replace_dir(new: Path, target: Path, trash: Path) -> None:
    """Move ``new`` to ``target``, moving an existing ``target`` to ``trash`` first."""
    if target.exists() or target.is_symlink():
        os.replace(target, trash)
    os.replace(new, target)


def _view_block(i: int, view: View, maps, pts, head_mesh, max_size, images: Path, row,
                line_field: LineField | None = None, worst: str | None = None) -> str:  # fmt: skip
    """Write view ``i``'s JPEGs into ``images``; returns its HTML block.

    ``maps`` is the view's ``(theta, conf)``, ``pts`` the map strands, ``row``
    its :func:`recon.metrics.view_metrics` row or None (then the caption gives
    the numbers at the report's size); with ``line_field``, a fourth picture;
    ``worst`` says why the view is flagged.
    """
    cam = view.camera
    h, w = _report_size(cam.height, cam.width, max_size)
    small = cam if (h, w) == cam.size else cam.resized(h, w)
    photo = np.asarray(view.image, dtype=np.uint8)
    if (h, w) != cam.size:
        photo = cv2.resize(photo, (w, h), interpolation=cv2.INTER_AREA)
    mask = np.asarray(view.mask, dtype=np.uint8) * 255
    if (h, w) != cam.size:
        mask = cv2.resize(mask, (w, h), interpolation=cv2.INTER_AREA)
    mask = mask > 127
    theta_m, conf = (a.astype(np.float32) for a in maps)
    theta_m, conf = _nearest(theta_m, h, w), np.nan_to_num(_nearest(conf, h, w))
    proj = project_strands(pts, small, head_mesh)
    theta_s, coverage = strand_orientation_image(proj, h, w)
    cmp = compare_view(theta_s, coverage, theta_m, conf, mask, CONFIDENT)
    drawn = draw_strands(photo, proj, max_strands=REPORT_OVERLAY_STRANDS, seed=i)
    overlay = cv2.addWeighted(drawn, 0.8, photo, 0.2, 0)
    name = f"{i:03d}_{_safe_name(view.stem)}"
    files = [
        (f"{name}_overlay.jpg", overlay, "photo with strands"),
        (f"{name}_orientation_error.jpg", error_image(photo, mask, cmp.error),
         "orientation error"),
        (f"{name}_mask.jpg", mask_image(photo, mask, cmp.footprint), "mask comparison"),
    ]  # fmt: skip
    shown = None
    if line_field is not None:
        depth = None if head_mesh is None else _head_depth(small, head_mesh)
        geo_rgb, shown = line_field_image(photo, small, line_field, depth, seed=i)
        files.append((f"{name}_line_field.jpg", geo_rgb, "hair volume and line field"))
    tags = []
    for fname, rgb, alt in files:
        _write_jpeg(images / fname, rgb)
        tags.append(_img(f"report/{fname}", f"{view.stem}: {alt}", h, w))
    if row is not None:
        caption = (
            f"orientation error {fmt_cell(row.get('orientation_error_deg'))}°, "
            f"mask IoU {fmt_cell(row.get('mask_iou'))}"
        )
    else:
        caption = (
            f"at report size: orientation error "
            f"{fmt_cell(cmp.row['orientation_error_deg'])}°, "
            f"mask IoU {fmt_cell(cmp.row['mask_iou'])}"
        )
    if shown is not None:
        caption += f", {shown} line points"
    flag, cls = "", "view"
    if worst is not None:
        flag, cls = f" &#9888; worst: {html.escape(worst)}", "view worst"
    return (
        f'<div class="{cls}"><div class="caption"><b>{html.escape(view.stem)}</b> '
        f"&mdash; {caption}{flag}</div>{''.join(tags)}</div>"
    )


def _head_depth(camera, head_mesh) -> np.ndarray:
    """``(H, W)`` depth of the head mesh in ``camera`` (inf where none)."""
    import torch

    from recon.project import head_depth

    verts = torch.as_tensor(np.asarray(head_mesh.vertices), dtype=torch.float64)
    faces = torch.as_tensor(np.asarray(head_mesh.faces))
    return head_depth(camera, verts, faces).numpy()


def _turntable_html(pts, views, frames: int, max_size: int, head_mesh, images: Path) -> str:
    if not frames or not len(pts):
        return ""
    tags = []
    tt_pts = pts[strand_subset(len(pts), REPORT_TURNTABLE_STRANDS, 2)]
    for cam, rgb in turntable(tt_pts, views, frames, max_size, head_mesh):
        _write_jpeg(images / cam.name, rgb)
        tags.append(_img(f"report/{cam.name}", cam.name, cam.height, cam.width))
    return "\n".join(tags)


def _check_options(metrics, history, turntable_frames, max_size) -> None:
    if not isinstance(metrics, Mapping):
        raise ValueError(f"metrics must be a dict, got {type(metrics).__name__}")
    if not isinstance(history, Mapping):
        raise ValueError(f"history must be a dict of lists, got {type(history).__name__}")
    if not isinstance(turntable_frames, numbers.Integral) or turntable_frames < 0:
        raise ValueError(f"turntable_frames must be an integer >= 0, got {turntable_frames!r}")
    if not isinstance(max_size, numbers.Integral) or max_size < 16:
        raise ValueError(f"max_size must be an integer >= 16, got {max_size!r}")


def write_report(
    out_dir,
    *,
    views: Sequence[View],
    strands: np.ndarray,
    orientations: Sequence[tuple[np.ndarray, np.ndarray]],
    metrics: dict,
    history: dict[str, list[float]],
    head_mesh=None,
    line_field: LineField | None = None,
    scene: str | None = None,
    title: str = "groomfit reconstruction",
    turntable_frames: int = 8,
    max_size: int = 384,
) -> Path:
    """Write the visual report of a reconstruction.

    Writes ``out_dir/report.html`` and its JPEGs under ``out_dir/report/``
    (long side <= ``max_size``): per view the photo with the projected strands
    (:data:`REPORT_OVERLAY_STRANDS`), the per-pixel orientation error and the
    mask comparison (both from :data:`REPORT_MAP_STRANDS` strands at the
    report's size), ``turntable_frames`` frames of the groom alone (and the
    head) orbiting its centre (:data:`REPORT_TURNTABLE_STRANDS`), the loss
    curves as inline SVG, and the metrics tables (``metrics["views"]``, a list
    of :func:`recon.metrics.view_metrics` rows, if present; every other entry
    as a scalar, a flattened dict, or a table for a dict of dicts such as
    ``metrics["stages"] = {name: {"seconds": s, "loss": x}}``). The page is
    self-contained (relative image paths, no scripts); the new report replaces
    an old one only once it is complete.

    Args:
        out_dir: output folder (created).
        views: the calibrated views.
        strands: ``(N, L, 3)`` world points, metres.
        orientations: per view ``(theta (H, W), conf (H, W))``.
        metrics: the reconstruction's numbers (JSON-like; None/NaN allowed).
        history: stage name -> per-iteration total loss (may be empty).
        head_mesh: optional head mesh in the capture frame.
        line_field: optional :class:`recon.report.line_field.LineField` of the
            geometry stage (capture frame): drawn as a fourth picture per view.
        scene: optional HTML of the 3D view (:func:`recon.viewer.scene_html`),
            written as ``report/scene.html`` and shown in the page.
        title: page title.
        turntable_frames: number of turntable frames (0: none).
        max_size: longest side of the report's images, pixels.

    Returns:
        the path of ``report.html``.
    """
    pts = as_strand_array(strands)
    maps = checked_orientations(views, orientations)
    _check_options(metrics, history, turntable_frames, max_size)
    svg = loss_svg(history)
    view_rows = metrics.get("views") or []
    if not isinstance(view_rows, Sequence) or not all(isinstance(r, Mapping) for r in view_rows):
        raise ValueError('metrics["views"] must be a list of dicts')
    by_stem = {str(r.get("view")): r for r in view_rows}

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".report-", dir=out))
    try:
        images = work / "report"
        images.mkdir()
        pts = pts[np.isfinite(pts).all(axis=(1, 2))]
        map_pts = pts[strand_subset(len(pts), REPORT_MAP_STRANDS, 1)]
        worst = dict(worst_views(view_rows))
        order = sorted(range(len(views)), key=lambda i: views[i].stem not in worst)  # stable
        blocks = [
            _view_block(i, views[i], maps[i], map_pts, head_mesh, max_size, images,
                        by_stem.get(views[i].stem), line_field, worst.get(views[i].stem))
            for i in order
        ]  # fmt: skip
        if scene is not None:
            (images / "scene.html").write_text(scene, encoding="utf-8")
        frames = _turntable_html(pts, views, int(turntable_frames), int(max_size), head_mesh,
                                 images)  # fmt: skip
        summary = (
            f"{len(pts)} strands of {pts.shape[1]} points, {len(views)} views"
            + (", with the head mesh" if head_mesh is not None else "")
            + f"; maps from {len(map_pts)} strands at report size, "
            f"confidence &ge; {CONFIDENT:g}."
        )
        page = _html_page(
            title,
            summary,
            metrics_html(metrics),
            views_table(view_rows) if view_rows else "",
            svg,
            frames,
            "\n".join(blocks),
            lines=line_field is not None,
            words=summary_html(metrics, view_rows),
            scene=scene is not None,
        )
        (work / "report.html").write_text(page, encoding="utf-8")
        _replace_dir(images, out / "report", work / "old-report")
        os.replace(work / "report.html", out / "report.html")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out / "report.html"
