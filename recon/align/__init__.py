"""Head alignment: the transform from the template head frame to the capture frame.

A capture's frame and scale are whatever structure-from-motion chose. The
template head (:mod:`prior.head`, metres, +y up, +z out of the face, origin
between the ears) is placed in it by

``X_capture = s * R @ (D * X_template) + t``

with ``R (3, 3)`` a rotation, ``s`` a uniform scale, ``t (3,)`` a translation
and ``D = per_axis_scale (3,)`` an optional per-axis head scale applied in the
head frame *before* the similarity. :class:`HeadAlignment` holds ``matrix =
[[s R, t], [0, 1]] (4, 4)`` and ``D`` apart; :attr:`HeadAlignment.affine` is
their product. When it is solved here, ``D`` is normalised to ``prod(D) = 1``
(its overall size lives in ``s``); an override file may hold any positive ``D``.

One module per part:

* :mod:`recon.align.transform` -- :class:`HeadAlignment` and the override file
  (:func:`save_head_transform`, :func:`load_head_alignment`);
* :mod:`recon.align.template` -- the template head data the costs query (SDF,
  vertex sample, :func:`template_landmarks`);
* :mod:`recon.align.costs` -- the cost terms of the cues: sparse SfM points,
  silhouettes (foreground masks with cameras), landmarks;
* :mod:`recon.align.start` -- initial poses: rotation search set, up from the
  cameras, Umeyama, mask centroids;
* :mod:`recon.align.solver` -- :func:`align_head`: checks the cues, scores the
  starts, refines the best with nlopt LN_BOBYQA, restarts from several seeds.

coverage bias of :mod:`recon.align.costs`). Limits: more than ~half the points on the hair breaks
the points path (a larger head fits the hair shell); landmarks alone are only
as good as the clicks (2 mm noise: ~5 mm).
"""

from __future__ import annotations

from recon.align.solver import MIN_POINTS, align_head, align_once
from recon.align.start import umeyama, up_from_cameras
from recon.align.template import LANDMARK_NAMES, template_landmarks
from recon.align.transform import (
    HeadAlignment,
    load_head_alignment,
    load_head_transform,
    save_head_transform,
)

__all__ = [
    "HeadAlignment",
    "LANDMARK_NAMES",
    "MIN_POINTS",
    "align_head",
    "align_once",
    "load_head_alignment",
    "load_head_transform",
    "save_head_transform",
    "template_landmarks",
    "umeyama",
    "up_from_cameras",
]
