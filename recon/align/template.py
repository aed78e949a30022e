"""What the alignment costs need of the template head: its SDF as a numpy
field, a fixed sample of vertices, centres and sizes for the initial guesses,
and the landmarks (:func:`template_landmarks`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from scipy.ndimage import map_coordinates

from prior.head import TemplateHead, above_hairline, template_head

__all__ = ["LANDMARK_NAMES", "HeadTemplate", "head_template", "template_landmarks"]

LANDMARK_NAMES = ("nose_tip", "chin", "left_ear", "right_ear")

_HEAD_SAMPLES = 800  # head vertices projected for the silhouette cost


@dataclass
class HeadTemplate:
    """The template head data of the alignment costs (m, head frame)."""

    values: np.ndarray  # (X, Y, Z) float64 SDF grid
    origin: np.ndarray  # (3,)
    upper: np.ndarray  # (3,)
    spacing: float
    samples: np.ndarray  # (S, 3) head vertices for silhouettes
    centre: np.ndarray  # (3,) bounding-box centre
    visible_centre: np.ndarray  # (3,) centre of the face/sides below the hairline
    spread: float  # median distance of the visible region's vertices from its median
    sil_radius: float  # equivalent radius of the head's silhouette (m)
    landmarks: dict

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Signed distance (m) at ``p (..., 3)`` -> ``(...,)``; the same field as
        :class:`prior.sdf.SDFGrid` (trilinear, box-distance extension)."""
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        q = np.clip(p, self.origin, self.upper)
        out = np.linalg.norm(p - q, axis=1)
        g = ((q - self.origin) / self.spacing).T
        return (map_coordinates(self.values, g, order=1, mode="nearest") + out).reshape(shape)


def template_landmarks(head: TemplateHead | None = None) -> dict[str, np.ndarray]:
    """Landmark positions ``(3,)`` (m, head frame), derived from the mesh.

    * ``nose_tip``: the frontmost vertex (largest z);
    * ``left_ear`` / ``right_ear``: the outermost vertex on the subject's left
      (largest x) / right (smallest x), i.e. the lateral tip of each ear;
    * ``chin``: among midline vertices (``|x| < 1 cm``) in front of the neck
      (``z > 5 cm``), the one farthest along the forward-down diagonal
      ``(0, -1, 1) / sqrt(2)``.
    """
    return {k: v.copy() for k, v in head_template(head or template_head()).landmarks.items()}


def _landmarks_of(v: np.ndarray) -> dict[str, np.ndarray]:
    mid = np.where((np.abs(v[:, 0]) < 0.01) & (v[:, 2] > 0.05))[0]
    chin = mid[np.argmax(v[mid, 2] - v[mid, 1])]
    return {
        "nose_tip": v[np.argmax(v[:, 2])].copy(),
        "chin": v[chin].copy(),
        "left_ear": v[np.argmax(v[:, 0])].copy(),
        "right_ear": v[np.argmin(v[:, 0])].copy(),
    }


@lru_cache(maxsize=4)
def head_template(head: TemplateHead) -> HeadTemplate:
    """The head's data for the costs (cached per head object)."""
    v = np.asarray(head.mesh.vertices, dtype=np.float64)
    sdf = head.sdf
    values = sdf.values.detach().cpu().numpy().astype(np.float64)
    origin = sdf.origin.detach().cpu().numpy().astype(np.float64)
    spacing = float(sdf.spacing)
    upper = origin + spacing * (np.array(values.shape) - 1)
    rng = np.random.default_rng(0)
    samples = v[np.sort(rng.choice(len(v), size=min(_HEAD_SAMPLES, len(v)), replace=False))]
    vis = v[~above_hairline(head.shape, v) & (v[:, 2] > -0.02) & (v[:, 1] > -0.16)]
    vis_centre = np.median(vis, axis=0)
    spread = float(np.median(np.linalg.norm(vis - vis_centre, axis=1)))
    # silhouette equivalent radius: mean over a front and a side view of
    # sqrt(area / pi), areas from the convex hull of the orthographic projection
    areas = [
        cv2.contourArea(cv2.convexHull(v[:, ax].astype(np.float32))) for ax in ([0, 1], [2, 1])
    ]
    sil_radius = float(np.mean(np.sqrt(np.array(areas) / np.pi)))
    return HeadTemplate(
        values,
        origin,
        upper,
        spacing,
        samples,
        0.5 * (v.min(axis=0) + v.max(axis=0)),
        vis_centre,
        spread,
        sil_radius,
        _landmarks_of(v),
    )
