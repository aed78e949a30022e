"""The line field against a ground-truth groom: precision, and how much of the
visible hair surface it covers.

The truth is first resampled to 1 mm between points (:func:`dense_truth`).
The *visible surface* of a groom is the set of its points that some view sees
in front: within ``layer`` (3 mm, the middle distance threshold) of the
nearest groom point in their 2-pixel cell of that view
(:func:`recon.project.visibility`), not behind the head. The covered fraction
at a threshold is the recall of the line field against those points only.
"""

from __future__ import annotations

import numpy as np
import torch

from recon.metrics.points import THRESHOLDS, oriented_scores, point_tangents
from recon.project import head_depth, visibility

__all__ = ["TRUTH_SPACING", "dense_truth", "line_scores", "visible_points"]

TRUTH_SPACING = 0.001
"""Metres between the points of the truth's strands when the line field is scored."""


def dense_truth(gt, spacing: float = TRUTH_SPACING):
    """``gt`` (:class:`prior.strands.Curves`) resampled by arc length so that its
    points are at most ``spacing`` apart: the line field samples the strands'
    curves, and a file's vertices may be centimetres apart (harolongo stores
    its strands as 21 vertices 13 mm apart)."""
    from prior.strands import Curves, resample_by_spacing

    points, counts = resample_by_spacing(gt.points, gt.counts, spacing)
    return Curves(points, counts)


@torch.no_grad()
def visible_points(points: np.ndarray, cameras, head_vertices: np.ndarray, head_faces: np.ndarray,
                   layer: float = 0.003, cell: int = 2) -> np.ndarray:  # fmt: skip
    """``(P,)`` bool: which of ``points (P, 3)`` some camera sees in front (all in one
    frame, e.g. the capture's; the head mesh ``(V, 3)``, ``(F, 3)`` in it too)."""
    pts = torch.from_numpy(np.asarray(points, np.float64))
    verts = torch.from_numpy(np.asarray(head_vertices, np.float64))
    faces = torch.from_numpy(np.asarray(head_faces))
    seen = torch.zeros(len(pts), dtype=torch.bool)
    for cam in cameras:
        from recon.distortion import project

        uv, z = project(pts, cam)
        _, front = visibility(uv, z, head_depth(cam, verts, faces).double(), cell=cell, layer=layer)
        seen |= front
    return seen.numpy()


def line_scores(points: np.ndarray, tangents: np.ndarray, gt, visible: np.ndarray, *,
                max_points: int | None = 200_000, seed: int = 0) -> dict[str, float]:  # fmt: skip
    """Precision of the line field ``points (N, 3)``, ``tangents (N, 3)`` against
    the groom ``gt`` (:class:`prior.strands.Curves`, same frame) and, per
    threshold, ``covered_<d>mm_<a>deg``: the fraction of the groom's
    ``visible (P,)`` points it matches. Also ``recall_*`` against every gt point."""
    g_pts = np.asarray(gt.points, np.float64)
    g_tan = point_tangents(g_pts, gt.counts)
    full = oriented_scores(points, tangents, g_pts, g_tan, max_points=max_points, seed=seed)
    vis = oriented_scores(points, tangents, g_pts[visible], g_tan[visible],
                          max_points=max_points, seed=seed)  # fmt: skip
    out = {k: v for k, v in full.items() if not k.startswith("f1")}
    for d, a in THRESHOLDS:
        out[f"covered_{d:g}mm_{a:g}deg"] = vis[f"recall_{d:g}mm_{a:g}deg"]
    out["visible_fraction"] = float(np.mean(visible))
    return out
