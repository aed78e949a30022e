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

Cues (any combination; every residual is measured in metres of the template
frame, so the costs do not depend on the capture's scale)
    *Points* ``(N, 3)`` -- sparse SfM points on the head and face. They are
    mapped into the template frame and looked up in the head's SDF (``d``,
    negative inside). Hair covers the top and back, so many points lie
    *outside* the head, and none should lie inside: the cost is asymmetric,
    Cauchy ``log(1 + r^2)`` inside and Geman-McClure ``r^2 / (1 + r^2)``
    outside, ``r = d / sigma``. Both are ``~r^2`` near the surface (noise does
    not bias the fit) but hair 1-3 cm out costs a bounded ~1 while a point as
    deep inside keeps pulling. (A symmetric Cauchy let the hair shell of the
    tests drag the head 1-2 cm outwards.) ``sigma`` narrows over the stages,
    12, 5, 2 mm (a final sigma set from the residual spread after the coarse
    stage came out too wide and let the hair pull again).

    *Silhouettes* -- per-view foreground masks (head + hair) with their
    :class:`~recon.camera.Camera`. *Containment*: the projected head must lie
    inside the foreground. A fixed sample of head vertices is projected; the
    positive part of the signed pixel distance to the foreground's edge
    (bilinear on a distance transform) times the pixel size at the vertex's
    depth is penalised like a point inside the head (Cauchy, weight
    ``_CONTAIN_WEIGHT``). Containment alone lets the head shrink, so when
    there are no points the head must also *reach* the outline: for rays
    through a sample of outline pixels, the positive part of the minimum SDF
    along the ray is penalised like a point outside the head (Geman-McClure).
    Hair makes the outline larger than the head and this coverage term then
    inflates and shifts the head towards the hair (~1-2 cm for a 1.5 cm
    shell); ``hair_masks`` remove outline pixels next to hair from it, which
    fixes that. With points, only containment is used (unless hair masks are
    given). Lens distortion is ignored (pinhole projection).

    *Landmarks* -- named 3D points in the capture frame matched to
    :func:`template_landmarks`; mean squared residual over ``sigma`` = 1 cm
    when they are the only cue, 3 cm next to other cues (they then keep the
    pose in the right basin but do not pull it off the surface fit: user
    clicks and the template's anatomy disagree by ~1 cm on real people).

Initialisation (needs no user input)
    * landmarks (>= 3) present: closed-form Umeyama similarity;
    * else points present: their coordinate-wise median and median spread give
      centre and scale (three scales around it, two centre hypotheses), and a
      coarse search over rotations is scored with a wide-sigma point cost;
    * else silhouettes: the least-squares crossing of the rays through the
      mask centroids gives the centre, the masks' areas the scale, and the same
      rotation search is scored with the silhouette cost.

    The rotation set is 12 yaws (30 degree steps) x 3 pitches (-20, 0, 20
    degrees) about an ``up`` direction when one is known, else 12 yaws about
    each of 30 up directions spread evenly over the sphere (any SfM frame).
    ``up`` comes from the argument, else from the cameras: photos are taken
    upright, so the cameras' image x axes are horizontal and their image-down
    axes point down on average (:func:`up_from_cameras`). The
    mean camera *centre* is not used: rings are often complete (no hint), and
    partial rings mostly face the subject, which would contradict any "the face
    is not there" rule.

Refinement
    Parameters: a rotation vector applied on the right of the start's rotation
    (radians, head frame, bounded to 40 degrees), ``log s`` (+-0.5 per run,
    and within x/÷ ``_SCALE_RANGE`` = 2 of the initial guess over all runs), the
    translation in decimetres of the template (+-1.5) and ``log D`` for x and
    y (+-0.2; z takes minus their sum). The ``_TOP_K`` best candidates (at
    least 45 degrees apart) get a short nlopt LN_BOBYQA run (bounded,
    derivative-free) at sigma 12 mm, the best two a longer one; the winner is
    refined at 5 mm, then at 2 mm (restarted while it runs out of
    evaluations), then with the per-axis scale when asked.

Measured (``tests/recon/test_align.py``; max over all template vertices, mm in
the template's scale): 1500 SfM-like points with 20 % hair-shell outliers and
1 mm noise <= 0.6 mm and 0.25 degrees; 6 head masks at 160 px <= 0.8 mm;
head + 1.5 cm hair masks with hair masks <= 2.5 mm, without them ~20 mm (the
coverage bias above). Limits: more than ~half the points on the hair breaks
the points path (a larger head fits the hair shell); landmarks alone are only
as good as the clicks (2 mm noise: ~5 mm).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import cv2
import nlopt
import numpy as np
from scipy.ndimage import map_coordinates

from prior import GroomfitError
from prior.head import TemplateHead, above_hairline, template_head
from recon.camera import Camera

__all__ = [
    "HeadAlignment",
    "LANDMARK_NAMES",
    "align_head",
    "load_head_alignment",
    "load_head_transform",
    "save_head_transform",
    "template_landmarks",
    "umeyama",
    "up_from_cameras",
]

LANDMARK_NAMES = ("nose_tip", "chin", "left_ear", "right_ear")

MIN_POINTS = 20
_MAX_POINTS = 4000  # more are subsampled (seeded)
_COARSE_POINTS = 400  # points used to score the rotation search
# m (template frame): search and coarse refinement, middle stage, fine stages (the
# fine one suits SfM noise ~1 mm in the template's scale and masks of ~2 mm pixels)
_SIGMAS = (0.012, 0.005, 0.002)
_LANDMARK_SIGMA = 0.01  # m: landmarks alone (the value only matters for `cost`)
_LANDMARK_SIGMA_WEAK = 0.03  # m: next to points/silhouettes, landmarks only hold the pose
# near the right basin (clicks and template landmarks disagree by ~1 cm on real people)
_HEAD_SAMPLES = 800  # head vertices projected for the silhouette cost
_OUTLINE_RAYS = 64  # outline pixels per view
_TOP_K = 6
_SCALE_RANGE = 2.0  # the solved scale stays within x/÷ this of the initial guess
_CONTAIN_WEIGHT = 3.0  # silhouettes: head outside the foreground vs outline not reached
_UNIT = 0.1  # translation parameter unit: decimetres of the template frame
_LOWER = np.array([-0.7, -0.7, -0.7, -0.5, -1.5, -1.5, -1.5, -0.2, -0.2])
_STEP = np.array([0.08, 0.08, 0.08, 0.05, 0.15, 0.15, 0.15, 0.02, 0.02])


# --------------------------------------------------------------------------- result


@dataclass
class HeadAlignment:
    """Template head frame -> capture frame.

    ``X_capture = matrix @ [per_axis_scale * X_template, 1]``.

    Attributes:
        matrix: ``(4, 4)`` similarity ``[[s R, t], [0, 1]]``, capture units.
        scale: ``s`` (capture units per template metre).
        per_axis_scale: ``(3,)`` head-frame scale applied before ``matrix``.
        cost: final value of the alignment cost (dimensionless; lower is better;
            ``0`` for an override).
        method: ``"<cues>/<init>"``, cues joined by ``+`` from ``points``,
            ``silhouettes``, ``landmarks``; init one of ``umeyama``,
            ``search``; or ``"override"`` for a loaded file.
    """

    matrix: np.ndarray
    scale: float
    per_axis_scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    cost: float = 0.0
    method: str = ""

    @property
    def rotation(self) -> np.ndarray:
        """``(3, 3)`` rotation ``R``."""
        return self.matrix[:3, :3] / self.scale

    @property
    def translation(self) -> np.ndarray:
        """``(3,)`` translation ``t`` (capture units)."""
        return self.matrix[:3, 3].copy()

    @property
    def affine(self) -> np.ndarray:
        """``(4, 4)`` full template -> capture map (``matrix @ diag(D, 1)``)."""
        return self.matrix @ np.diag([*self.per_axis_scale, 1.0])

    def to_capture(self, points: np.ndarray) -> np.ndarray:
        """Template-frame ``points (..., 3)`` (m) -> capture frame ``(..., 3)``."""
        p = np.asarray(points, dtype=np.float64) * self.per_axis_scale
        return p @ self.matrix[:3, :3].T + self.matrix[:3, 3]

    def to_template(self, points: np.ndarray) -> np.ndarray:
        """Capture-frame ``points (..., 3)`` -> template frame ``(..., 3)`` (m)."""
        p = np.asarray(points, dtype=np.float64) - self.matrix[:3, 3]
        return (p @ self.rotation) / self.scale / self.per_axis_scale

    def head_frame_cameras(self, cameras: Sequence[Camera]) -> list[Camera]:
        """``cameras`` re-expressed in the template head frame (metres). The
        per-axis scale is not a similarity and stays with the head: the head
        seen by these cameras is the template scaled by ``per_axis_scale``."""
        inverse = np.linalg.inv(self.matrix)
        return [c.transformed(inverse) for c in cameras]


# --------------------------------------------------------------------------- override file


def save_head_transform(path, alignment: HeadAlignment) -> None:
    """Write ``{"matrix": [[4 x 4]], "per_axis_scale": [sx, sy, sz], ...}`` (JSON).

    The map is ``X_capture = matrix @ [per_axis_scale * X_template, 1]``;
    ``scale``, ``cost`` and ``method`` are written for information only.
    """
    data = {
        "matrix": np.asarray(alignment.matrix, dtype=float).tolist(),
        "per_axis_scale": np.asarray(alignment.per_axis_scale, dtype=float).tolist(),
        "scale": float(alignment.scale),
        "cost": float(alignment.cost),
        "method": alignment.method,
    }
    Path(path).write_text(json.dumps(data, indent=2) + "\n")


def load_head_alignment(path) -> HeadAlignment:
    """Read a head-transform override file (see :func:`save_head_transform`).

    ``per_axis_scale`` is optional (default ones). Raises :class:`GroomfitError`
    for an unreadable file, a matrix that is not ``4 x 4``, not finite, or not
    a similarity with positive scale (``[[s R, t], [0, 0, 0, 1]]``, ``R`` a
    rotation to 1e-4), or a per-axis scale that is not 3 positive numbers.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise GroomfitError(f"head transform {path}: cannot read JSON ({e})") from None
    if not isinstance(data, dict) or "matrix" not in data:
        raise GroomfitError(f"head transform {path}: expected an object with a 'matrix' key")
    try:
        m = np.asarray(data["matrix"], dtype=np.float64)
        d = np.asarray(data.get("per_axis_scale", [1.0, 1.0, 1.0]), dtype=np.float64)
    except (TypeError, ValueError):
        raise GroomfitError(
            f"head transform {path}: matrix and per_axis_scale must be numbers"
        ) from None
    if m.shape != (4, 4):
        raise GroomfitError(f"head transform {path}: matrix must be 4 x 4, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise GroomfitError(f"head transform {path}: matrix has non-finite values")
    if d.shape != (3,) or not np.isfinite(d).all() or (d <= 0).any():
        raise GroomfitError(f"head transform {path}: per_axis_scale must be 3 positive numbers")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise GroomfitError(f"head transform {path}: last matrix row must be [0, 0, 0, 1]")
    a = m[:3, :3]
    det = np.linalg.det(a)
    s = np.cbrt(det) if det > 0 else 0.0
    if s <= 0 or not np.allclose(a.T @ a / (s * s), np.eye(3), atol=1e-4):
        raise GroomfitError(
            f"head transform {path}: matrix is not a similarity (s * rotation, s > 0)"
        )
    return HeadAlignment(m, float(s), d, 0.0, "override")


def load_head_transform(path) -> np.ndarray:
    """The ``(4, 4)`` template -> capture affine of an override file, per-axis
    scale included (``matrix @ diag(sx, sy, sz, 1)``)."""
    return load_head_alignment(path).affine


# --------------------------------------------------------------------------- template data


@dataclass
class _Template:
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
    return {k: v.copy() for k, v in _template(head or template_head()).landmarks.items()}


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
def _template(head: TemplateHead) -> _Template:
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
    return _Template(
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


# --------------------------------------------------------------------------- geometry helpers


def _rodrigues(w: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3)
    k = w / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def _rot_y(deg: float) -> np.ndarray:
    return _rodrigues(np.array([0.0, np.radians(deg), 0.0]))


def _rot_x(deg: float) -> np.ndarray:
    return _rodrigues(np.array([np.radians(deg), 0.0, 0.0]))


def _rotation_from_to(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit ``a`` to unit ``b``."""
    axis = np.cross(a, b)
    c = float(np.clip(a @ b, -1.0, 1.0))
    if np.linalg.norm(axis) < 1e-9:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 0.0, 1.0])
        return _rodrigues(np.pi * perp / np.linalg.norm(perp))
    return _rodrigues(axis / np.linalg.norm(axis) * np.arccos(c))


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), z, r * np.sin(phi)], axis=1)  # (n, 3), "z" on y


def _rotation_candidates(up: np.ndarray | None) -> list[np.ndarray]:
    """Template -> capture rotations for the coarse search (see module doc)."""
    yaws = np.arange(0.0, 360.0, 30.0)
    e_y = np.array([0.0, 1.0, 0.0])
    if up is not None:
        base = _rotation_from_to(e_y, up)
        return [base @ _rot_y(y) @ _rot_x(p) for y in yaws for p in (0.0, -20.0, 20.0)]
    out = []
    for u in _fibonacci_sphere(30):
        base = _rotation_from_to(e_y, u)
        out.extend(base @ _rot_y(y) for y in yaws)
    return out


def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991).

    Args:
        src, dst: ``(N, 3)`` corresponding points, ``N >= 3``, not collinear.

    Returns:
        ``R (3, 3)`` (a rotation, never a reflection), ``s``, ``t (3,)``.
    """
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    var_s = (a * a).sum() / len(src)
    cov = b.T @ a / len(src)
    u, sv, vt = np.linalg.svd(cov)
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    R = u @ np.diag(sign) @ vt
    s = float((sv * sign).sum() / var_s)
    return R, s, mu_d - s * R @ mu_s


def up_from_cameras(cameras: Sequence[Camera]) -> np.ndarray | None:
    """World up ``(3,)`` from upright photos, or ``None`` when they do not say.

    Upright (unrolled) cameras have image +x axes (``R[0]`` in world)
    perpendicular to up, so up is the direction most perpendicular to all of
    them (the last right-singular vector of the stacked axes) when they span a
    plane (second singular value > 0.2 of the first); its sign, and the answer
    when they do not span a plane, come from minus the mean image-down axis
    (``R[1]``). ``None`` when the down axes disagree (mean length < 0.5).
    """
    if not cameras:
        return None
    down = np.mean([c.R[1] for c in cameras], axis=0)
    n = float(np.linalg.norm(down))
    if n < 0.5:
        return None
    up = -down / n
    rights = np.stack([c.R[0] for c in cameras])
    _, sv, vt = np.linalg.svd(rights)
    if len(cameras) >= 2 and sv[1] > 0.2 * sv[0]:
        axis = vt[2]
        if abs(axis @ up) > 0.5:  # a tilted ring must still agree with the photos' down
            up = axis if axis @ up > 0 else -axis
    return up


# --------------------------------------------------------------------------- parameterisation


@dataclass
class _Base:
    """The pose parameters are offsets from this pose (see the module docstring)."""

    R: np.ndarray
    s: float
    t: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.ones(3))

    def decode(self, x: np.ndarray):
        """Parameters ``(7,)`` or ``(9,)`` -> ``(R, s, t, D)``."""
        R = self.R @ _rodrigues(x[:3])
        s = self.s * float(np.exp(x[3]))
        t = self.t + self.s * _UNIT * x[4:7]
        D = self.D * np.exp([x[7], x[8], -x[7] - x[8]]) if len(x) > 7 else self.D
        return R, s, t, D

    def rebase(self, x: np.ndarray) -> _Base:
        """The pose of parameters ``x``, as a new base."""
        return _Base(*self.decode(x))


def _diverse(bases: list[_Base], k: int, min_deg: float = 45.0) -> list[_Base]:
    """The first ``k`` of ``bases`` (best first) whose rotations differ by more
    than ``min_deg`` from every one picked before (so that the refinement does
    not spend all its starts in one basin); topped up in order if too few."""
    picked: list[_Base] = []
    cos_min = np.cos(np.radians(min_deg))
    for b in bases:
        if all((np.trace(b.R.T @ p.R) - 1) / 2 < cos_min for p in picked):
            picked.append(b)
            if len(picked) == k:
                return picked
    rest = [b for b in bases if not any(b is p for p in picked)]
    return picked + rest[: k - len(picked)]


def _to_template(p: np.ndarray, R, s, t, D) -> np.ndarray:
    return ((p - t) @ R) / s / D


# --------------------------------------------------------------------------- cost terms


def _cauchy(r: np.ndarray) -> np.ndarray:
    """``log(1 + r^2)``: robust, unbounded (slowly growing)."""
    return np.log1p(r * r)


def _geman_mcclure(r: np.ndarray) -> np.ndarray:
    """``r^2 / (1 + r^2)``: bounded by 1, the same curvature as :func:`_cauchy` at 0."""
    r2 = r * r
    return r2 / (1.0 + r2)


def _asymmetric(d: np.ndarray, sigma: float) -> np.ndarray:
    """Robust cost of signed distances ``d`` (m): Cauchy inside (``d < 0``),
    Geman-McClure outside; both ``~(d / sigma)^2`` near the surface, so noise
    does not bias the fit, but hair 1-3 cm outside costs a bounded ~1 while a
    point as deep inside keeps pulling."""
    r = d / sigma
    return np.where(d < 0, _cauchy(r), _geman_mcclure(r))


class _PointsTerm:
    def __init__(self, points: np.ndarray, tmpl: _Template) -> None:
        self.points = points
        self.tmpl = tmpl

    def __call__(self, R, s, t, D, sigma: float, points: np.ndarray | None = None) -> float:
        p = self.points if points is None else points
        d = self.tmpl.sdf(_to_template(p, R, s, t, D))
        return float(_asymmetric(d, sigma).mean())


class _LandmarkTerm:
    def __init__(self, names: list[str], capture: np.ndarray, tmpl: _Template) -> None:
        self.capture = capture  # (L, 3)
        self.template = np.stack([tmpl.landmarks[n] for n in names])  # (L, 3)

    def __call__(self, R, s, t, D, sigma: float) -> float:
        mapped = s * (self.template * D) @ R.T + t
        r = np.linalg.norm(mapped - self.capture, axis=1) / s / sigma
        return float((r * r).mean())


class _SilhouetteTerm:
    """Silhouette cost of a pose (see the module docstring), vectorised over views.

    Args:
        masks: ``V`` foreground masks ``(H_v, W_v)``.
        cameras: the ``V`` matching cameras (capture frame).
        tmpl: template data.
        rng: picks the outline pixels.
    """

    def __init__(
        self,
        masks,
        cameras,
        tmpl: _Template,
        rng: np.random.Generator,
        *,
        coverage: bool = True,
        hair_masks=None,
    ) -> None:
        self.tmpl = tmpl
        self.coverage = coverage
        n = len(cameras)
        self.Rs = np.stack([c.R for c in cameras])  # (V, 3, 3)
        self.ts = np.stack([c.t for c in cameras])  # (V, 3)
        self.Ks = np.stack([c.K for c in cameras])  # (V, 3, 3)
        self.f = 0.5 * (self.Ks[:, 0, 0] + self.Ks[:, 1, 1])  # (V,)
        self.centres = np.stack([c.center for c in cameras])  # (V, 3)
        self.hi = np.array([[c.width - 1, c.height - 1] for c in cameras], dtype=np.float64)
        hmax = max(c.height for c in cameras)
        wmax = max(c.width for c in cameras)
        outside = np.zeros((n, hmax, wmax))
        rays = np.zeros((n, _OUTLINE_RAYS, 3))
        weights = np.zeros((n, _OUTLINE_RAYS))
        for i, (mask, cam) in enumerate(zip(masks, cameras, strict=True)):
            fg = _foreground(mask, cam, i)
            # signed distance (px) from each pixel centre to the foreground's edge,
            # positive outside: zero on the edge after bilinear interpolation
            out = cv2.distanceTransform(1 - fg, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            inn = cv2.distanceTransform(fg, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            outside[i, : cam.height, : cam.width] = np.where(fg > 0, 0.5 - inn, out - 0.5)
            edge = fg.astype(bool) & ~cv2.erode(fg, np.ones((3, 3), np.uint8)).astype(bool)
            if hair_masks is not None:
                hair = _foreground(hair_masks[i], cam, i, "hair mask", allow_empty=True)
                edge &= ~cv2.dilate(hair, np.ones((5, 5), np.uint8)).astype(bool)
            rows, cols = np.nonzero(edge)
            if len(rows) == 0:
                continue  # the whole outline is hair: no coverage from this view
            pick = rng.choice(len(rows), size=_OUTLINE_RAYS, replace=len(rows) < _OUTLINE_RAYS)
            pix = np.stack([cols[pick], rows[pick], np.ones(_OUTLINE_RAYS)], axis=1)
            d = np.linalg.solve(cam.K, pix.T.astype(np.float64)).T @ cam.R  # world: R^T d
            rays[i] = d / np.linalg.norm(d, axis=1, keepdims=True)
            weights[i] = 1.0
        self.outside = outside.reshape(-1)
        self.stride = (hmax * wmax, wmax)
        self.rays = rays
        self.weights = weights
        self.coarse_rays = _OUTLINE_RAYS // 2
        self.coarse_samples = len(tmpl.samples) // 2
        if coverage and not weights.any():
            raise GroomfitError("align_head: the hair masks cover the whole outline of every view")

    def _outside_px(self, view: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Bilinear pixel distance to the foreground at ``(u, v)`` of each view,
        extended beyond the image by the distance to its border."""
        hi = self.hi[view]
        cu = np.clip(u, 0.0, hi[..., 0])
        cv = np.clip(v, 0.0, hi[..., 1])
        beyond = np.hypot(u - cu, v - cv)
        u0 = np.minimum(np.floor(cu), np.maximum(hi[..., 0] - 1, 0)).astype(np.int64)
        v0 = np.minimum(np.floor(cv), np.maximum(hi[..., 1] - 1, 0)).astype(np.int64)
        fu, fv = cu - u0, cv - v0
        base = view * self.stride[0] + v0 * self.stride[1] + u0
        o = self.outside
        top = o[base] + (o[base + 1] - o[base]) * fu
        bottom = (
            o[base + self.stride[1]]
            + (o[base + self.stride[1] + 1] - o[base + self.stride[1]]) * fu
        )
        return top + (bottom - top) * fv + beyond

    def __call__(self, R, s, t, D, sigma: float, coarse: bool = False) -> float:
        tmpl = self.tmpl
        samples = tmpl.samples[: self.coarse_samples] if coarse else tmpl.samples
        nr = self.coarse_rays if coarse else self.rays.shape[1]
        rays, weights = self.rays[:, :nr], self.weights[:, :nr]

        # containment: projected head samples must fall on the foreground
        head = s * (samples * D) @ R.T + t  # (S, 3)
        cam = np.einsum("vij,sj->vsi", self.Rs, head) + self.ts[:, None]  # (V, S, 3)
        z = cam[..., 2]
        zs = np.maximum(z, 1e-9)
        x, y = cam[..., 0] / zs, cam[..., 1] / zs
        K = self.Ks
        u = K[:, 0, 0, None] * x + K[:, 0, 1, None] * y + K[:, 0, 2, None]
        v = K[:, 1, 1, None] * y + K[:, 1, 2, None]
        view = np.broadcast_to(np.arange(len(K))[:, None], u.shape)
        px = zs / (self.f[:, None] * s)  # one pixel in template metres at each sample
        e = np.maximum(self._outside_px(view, u, v), 0.0) * px
        e = np.where(z > 1e-9, e, 0.1)
        contain = float(_cauchy(e / sigma).mean()) * _CONTAIN_WEIGHT
        if not self.coverage:
            return contain

        # coverage: rays through outline pixels must reach the head
        o = _to_template(self.centres, R, s, t, D)  # (V, 3)
        d = (rays @ R) / D  # (V, M, 3)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        tc = np.einsum("vmk,vk->vm", d, tmpl.centre - o)  # (V, M) closest to the centre
        best = tc
        for offsets in _RAY_STEPS:
            steps = best[..., None] + offsets
            vals = tmpl.sdf(o[:, None, None] + steps[..., None] * d[:, :, None])  # (V, M, T)
            i = np.argmin(vals, axis=-1)
            best = np.take_along_axis(steps, i[..., None], axis=-1)[..., 0]
            m = np.take_along_axis(vals, i[..., None], axis=-1)[..., 0]
        rho = _geman_mcclure(np.maximum(m, 0.0) / sigma)  # (V, M)
        cover = float((rho * weights).sum() / weights.sum())
        return contain + cover


# samples along an outline ray (m from the point closest to the head centre), then
# two rounds around the best so far: the minimum SDF to ~0.05 mm on a grazing ray
_RAY_STEPS = (
    np.linspace(-0.15, 0.15, 7),
    np.linspace(-0.025, 0.025, 5),
    np.linspace(-0.012, 0.012, 5),
)


def _foreground(
    mask, cam: Camera, i: int, what: str = "mask", allow_empty: bool = False
) -> np.ndarray:
    """``(H, W)`` uint8 0/1 foreground of ``mask`` (checked against ``cam``)."""
    m = np.asarray(mask)
    if m.ndim == 3:
        m = m[..., 0]
    if m.shape != (cam.height, cam.width):
        raise GroomfitError(
            f"align_head: {what} {i} is {m.shape[:2]}, camera {cam.name!r} is "
            f"{(cam.height, cam.width)}"
        )
    if m.dtype != bool and not np.isfinite(m).all():
        raise GroomfitError(f"align_head: {what} {i} has non-finite values")
    fg = (m > 0.5).astype(np.uint8)
    if allow_empty:
        return fg
    if fg.sum() < 20:
        raise GroomfitError(f"align_head: {what} {i} ({cam.name!r}) is empty")
    if fg.all():
        raise GroomfitError(f"align_head: {what} {i} ({cam.name!r}) has no background")
    return fg


def _silhouette_init(
    masks: Sequence[np.ndarray], cameras: Sequence[Camera], tmpl: _Template
) -> tuple[np.ndarray, float]:
    """Head centre ``(3,)`` and scale guess from the masks' centroids and areas."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    rays = []
    for mask, cam in zip(masks, cameras, strict=True):
        m = np.asarray(mask)
        m = (m[..., 0] if m.ndim == 3 else m) > 0.5
        rows, cols = np.nonzero(m)
        d = np.linalg.solve(cam.K, [cols.mean(), rows.mean(), 1.0]) @ cam.R
        d /= np.linalg.norm(d)
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ cam.center
        rays.append((cam, float(m.sum())))
    if np.linalg.matrix_rank(A, tol=1e-6) < 3:
        raise GroomfitError("align_head: the masks' views do not intersect (need 2+ views)")
    centre = np.linalg.solve(A, b)
    sizes = []
    for cam, area in rays:
        depth = (cam.R @ centre + cam.t)[2]
        if depth > 0:
            f = 0.5 * (cam.K[0, 0] + cam.K[1, 1])
            sizes.append(np.sqrt(area / np.pi) * depth / f / tmpl.sil_radius)
    if not sizes:
        raise GroomfitError("align_head: the head is behind every camera")
    return centre, float(np.median(sizes))


# --------------------------------------------------------------------------- optimisation


def _bobyqa(
    f,
    x0: np.ndarray,
    maxeval: int,
    xtol: float = 1e-6,
    log_scale: tuple[float, float] | None = None,
) -> tuple[np.ndarray, float, bool]:
    """Minimise ``f`` from ``x0`` with LN_BOBYQA inside the module's bounds
    (``log_scale``: tighter ``(lower, upper)`` for parameter 3, the log scale);
    returns the best point seen, its value and whether it converged (did not
    run out of evaluations)."""
    n = len(x0)
    lower, upper = _LOWER[:n].copy(), -_LOWER[:n]
    if log_scale is not None:
        lower[3], upper[3] = max(lower[3], log_scale[0]), min(upper[3], log_scale[1])
    x0 = np.clip(x0, lower, upper)
    best = [np.inf, x0.copy()]
    count = [0]

    def objective(x, grad):
        count[0] += 1
        v = f(x)
        if v < best[0]:
            best[0], best[1] = v, np.array(x, dtype=np.float64)
        return v

    opt = nlopt.opt(nlopt.LN_BOBYQA, n)
    opt.set_lower_bounds(lower)
    opt.set_upper_bounds(upper)
    opt.set_min_objective(objective)
    opt.set_initial_step(_STEP[:n])
    opt.set_xtol_abs(xtol)
    opt.set_ftol_rel(1e-10)
    opt.set_maxeval(maxeval)
    try:
        opt.optimize(x0)
    except (nlopt.RoundoffLimited, RuntimeError, ValueError):
        pass  # keep the best point seen
    return best[1], float(best[0]), count[0] < maxeval


# --------------------------------------------------------------------------- public entry point


def _check_points(points) -> np.ndarray:
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise GroomfitError("align_head: points must be an (N, 3) array of numbers") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise GroomfitError(f"align_head: points must be (N, 3), got shape {p.shape}")
    if not np.isfinite(p).all():
        raise GroomfitError("align_head: points have non-finite values")
    if len(p) < MIN_POINTS:
        raise GroomfitError(f"align_head: need at least {MIN_POINTS} points, got {len(p)}")
    if np.ptp(p, axis=0).max() <= 0:
        raise GroomfitError("align_head: all points are the same")
    return p


def _check_landmarks(landmarks: Mapping) -> tuple[list[str], np.ndarray]:
    names, pts = [], []
    for name, value in landmarks.items():
        if name not in LANDMARK_NAMES:
            raise GroomfitError(
                f"align_head: unknown landmark {name!r} (known: {', '.join(LANDMARK_NAMES)})"
            )
        try:
            v = np.asarray(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise GroomfitError(f"align_head: landmark {name!r} is not 3 numbers") from None
        if v.shape != (3,) or not np.isfinite(v).all():
            raise GroomfitError(f"align_head: landmark {name!r} must be 3 finite numbers")
        names.append(name)
        pts.append(v)
    return names, np.array(pts).reshape(-1, 3)


def _align_once(
    points: np.ndarray | None = None,
    masks: Sequence[np.ndarray] | None = None,
    cameras: Sequence[Camera] | None = None,
    landmarks: Mapping[str, Sequence[float]] | None = None,
    *,
    hair_masks: Sequence[np.ndarray] | None = None,
    up: Sequence[float] | None = None,
    per_axis_scale: bool = False,
    seed: int = 0,
    head: TemplateHead | None = None,
) -> HeadAlignment:
    """Solve the template -> capture transform from whatever the capture offers.

    Args:
        points: ``(N, 3)`` sparse SfM points (capture frame), ``N >= 20``; hair,
            background and noise allowed.
        masks: per-view foreground masks ``(H, W)`` (bool, or numbers > 0.5 for
            foreground) of the whole head + hair, one per camera.
        cameras: the views of ``masks`` (capture frame). Without masks they only
            provide the ``up`` hint.
        landmarks: ``{name: (3,)}`` capture-frame points, names from
            :data:`LANDMARK_NAMES`; 3 or more give the closed-form initialisation.
        hair_masks: optional per-view hair masks like ``masks``: outline pixels
            within 2 px of hair are not asked to touch the head (and the outline
            term is then used next to points too).
        up: optional ``(3,)`` capture-frame up direction (overrides the cameras').
        per_axis_scale: also solve a head-frame per-axis scale (product 1).
        seed: seeds the subsampling of points and outline pixels.
        head: the template head (default :func:`prior.head.template_head`).

    Returns:
        :class:`HeadAlignment`.

    Raises:
        GroomfitError: no usable input, too few or non-finite points, masks
            without matching cameras or empty, unknown, too few (alone) or
            collinear landmarks, bad ``up``.
    """
    head = head or template_head()
    tmpl = _template(head)
    rng = np.random.default_rng(seed)
    nlopt.srand(int(seed))

    terms: dict[str, object] = {}
    coarse_points = None
    if points is not None:
        p = _check_points(points)
        if len(p) > _MAX_POINTS:
            p = p[np.sort(rng.choice(len(p), size=_MAX_POINTS, replace=False))]
        terms["points"] = _PointsTerm(p, tmpl)
        n_coarse = min(len(p), _COARSE_POINTS)
        coarse_points = p[np.sort(rng.choice(len(p), size=n_coarse, replace=False))]
    cameras = list(cameras) if cameras is not None else []
    if masks is not None:
        masks = list(masks)
        if not cameras:
            raise GroomfitError("align_head: masks need their cameras")
        if len(masks) != len(cameras):
            raise GroomfitError(
                f"align_head: {len(masks)} masks for {len(cameras)} cameras (need one each)"
            )
        if not masks:
            masks = None
        else:
            if hair_masks is not None and len(hair_masks) != len(masks):
                raise GroomfitError(
                    f"align_head: {len(hair_masks)} hair masks for {len(masks)} masks"
                )
            terms["silhouettes"] = _SilhouetteTerm(
                masks,
                cameras,
                tmpl,
                rng,
                coverage=points is None or hair_masks is not None,
                hair_masks=hair_masks,
            )
    lm_names: list[str] = []
    if landmarks:
        lm_names, lm_points = _check_landmarks(landmarks)
        terms["landmarks"] = _LandmarkTerm(lm_names, lm_points, tmpl)
    if not terms:
        raise GroomfitError(
            "align_head: nothing to align to: give points, masks with cameras, or landmarks"
        )
    if set(terms) == {"landmarks"} and len(lm_names) < 3:
        raise GroomfitError(f"align_head: landmarks alone need at least 3, got {len(lm_names)}")
    if up is not None:
        up = np.asarray(up, dtype=np.float64).reshape(-1)
        if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) < 1e-12:
            raise GroomfitError("align_head: up must be 3 finite numbers, not all zero")
        up = up / np.linalg.norm(up)
    else:
        up = up_from_cameras(cameras)

    def total(R, s, t, D, sigma: float, coarse: bool = False) -> float:
        c = 0.0
        for name, term in terms.items():
            if name == "points":
                c += term(R, s, t, D, sigma, coarse_points if coarse else None)
            elif name == "silhouettes":
                c += term(R, s, t, D, sigma, coarse=coarse)
            else:
                c += term(R, s, t, D, _LANDMARK_SIGMA if len(terms) == 1 else _LANDMARK_SIGMA_WEAK)
        return c

    # ---- initial candidates
    if len(lm_names) >= 3:
        src = np.stack([tmpl.landmarks[n] for n in lm_names])
        centred = lm_points - lm_points.mean(axis=0)
        sv = np.linalg.svd(centred, compute_uv=False)
        if sv[1] <= 1e-3 * sv[0]:
            raise GroomfitError("align_head: the landmarks are collinear")
        R, s, t = umeyama(src, lm_points)
        if not s > 0:
            raise GroomfitError("align_head: the landmarks give a degenerate transform")
        starts, init = [_Base(R, s, t)], "umeyama"
    else:
        init = "search"
        if coarse_points is not None:
            centre = np.median(coarse_points, axis=0)
            spread = float(np.median(np.linalg.norm(coarse_points - centre, axis=1)))
            s0, refs = spread / tmpl.spread, (tmpl.visible_centre, tmpl.centre)
            cue = "points"
        else:
            centre, s0 = _silhouette_init(masks, cameras, tmpl)
            refs, cue = (tmpl.centre,), "silhouettes"
        scored = []
        for R in _rotation_candidates(up):
            for k in (0.8, 1.0, 1.25):
                for ref in refs:
                    base = _Base(R, s0 * k, centre - s0 * k * R @ ref)
                    args = (base.R, base.s, base.t, np.ones(3))
                    if cue == "points":
                        c = terms["points"](*args, _SIGMAS[0], coarse_points)
                    else:
                        c = terms["silhouettes"](*args, _SIGMAS[0], coarse=True)
                    scored.append((c, len(scored), base))
        scored.sort(key=lambda e: (e[0], e[1]))
        starts = _diverse([b for _, _, b in scored], _TOP_K)

    # The scale stays within _SCALE_RANGE of the initial guess over all the
    # refinements together: each run rebases, and without a total bound the
    # runs compound towards a degenerate minimum (a head tens of times too big,
    # all points shrunk onto one patch of its surface, at a *lower* cost).
    s_ref = starts[0].s if init == "umeyama" else s0

    def scale_bounds(b: _Base) -> tuple[float, float]:
        return (np.log(s_ref / _SCALE_RANGE / b.s), np.log(s_ref * _SCALE_RANGE / b.s))

    # ---- coarse refinement of each start (a short run each, then the best two
    # continue: successive halving); the best again at narrowing sigmas
    def coarse(b: _Base, maxeval: int) -> tuple[_Base, float]:
        x, c, _ = _bobyqa(
            lambda x: total(*b.decode(x), _SIGMAS[0], coarse=True), np.zeros(7), maxeval, 1e-3,
            scale_bounds(b),
        )  # fmt: skip
        return b.rebase(x), c

    runs = sorted((coarse(b, 60) for b in starts), key=lambda e: e[1])
    runs = sorted((coarse(b, 120) for b, _ in runs[:2]), key=lambda e: e[1])
    base = runs[0][0]
    x, _, _ = _bobyqa(
        lambda x: total(*base.decode(x), _SIGMAS[1]), np.zeros(7), 200, 1e-4, scale_bounds(base)
    )
    base = base.rebase(x)
    for n in (7, 9) if per_axis_scale else (7,):
        for _ in range(3):  # restart around the result while evaluations run out
            x, cost, done = _bobyqa(
                lambda x, b=base: total(*b.decode(x), _SIGMAS[2]), np.zeros(n), 400, 1e-6,
                scale_bounds(base),
            )  # fmt: skip
            base = base.rebase(x)
            if done:
                break
    D = base.D
    matrix = np.eye(4)
    matrix[:3, :3] = base.s * base.R
    matrix[:3, 3] = base.t
    cues = "+".join(k for k in ("points", "silhouettes", "landmarks") if k in terms)
    return HeadAlignment(matrix, float(base.s), D, float(cost), f"{cues}/{init}")


_RESTARTS = 4  # searches from differently subsampled cues; the lowest cost wins


def align_head(
    points: np.ndarray | None = None,
    masks: Sequence[np.ndarray] | None = None,
    cameras: Sequence[Camera] | None = None,
    landmarks: Mapping[str, Sequence[float]] | None = None,
    *,
    hair_masks: Sequence[np.ndarray] | None = None,
    up: Sequence[float] | None = None,
    per_axis_scale: bool = False,
    seed: int = 0,
    head: TemplateHead | None = None,
) -> HeadAlignment:
    """Solve the template -> capture transform from whatever the capture offers.

    The arguments are those of :func:`_align_once`, which this runs from
    ``_RESTARTS`` seeds (``seed``, ``seed + 1``, ...) when there are no
    landmarks, keeping the lowest-cost result: a single search lands in the
    face-backwards minimum for about a third of the seeds on the benchmark
    scenes (150 mm off, at a clearly higher cost: 0.77-0.82 against
    0.53-0.59), and the restarts remove it. (Without the total scale bound of
    the refinement a restart could also end in a head ~30x too big at a
    *lower* cost, 0.38-0.40 on long_wavy: the lowest cost then was the wrong one.)
    """
    kwargs = dict(
        points=points, masks=masks, cameras=cameras, landmarks=landmarks, hair_masks=hair_masks,
        up=up, per_axis_scale=per_axis_scale, head=head,
    )  # fmt: skip
    restarts = 1 if landmarks is not None and len(landmarks) >= 3 else _RESTARTS
    best = None
    for k in range(restarts):
        a = _align_once(seed=seed + k, **kwargs)
        if best is None or a.cost < best.cost:
            best = a
    return best
