"""The head alignment solver: :func:`align_head` and one search, :func:`align_once`.

Initialisation (needs no user input; rotations and up in :mod:`recon.align.start`)
    * landmarks (>= 3) present: closed-form Umeyama similarity;
    * else points present: their coordinate-wise median and median spread give
      centre and scale (three scales around it, two centre hypotheses), and a
      coarse search over rotations is scored with a wide-sigma point cost;
    * else silhouettes: the least-squares crossing of the rays through the
      mask centroids gives the centre, the masks' areas the scale, and the same
      rotation search is scored with the silhouette cost.

Refinement
    Parameters: a rotation vector applied on the right of the start's rotation
    (radians, head frame, bounded to 40 degrees), ``log s`` (+-0.5 per run,
    and within x/÷ :data:`SCALE_RANGE` = 2 of the initial guess over all runs), the
    translation in decimetres of the template (+-1.5) and ``log D`` for x and
    y (+-0.2; z takes minus their sum). The ``_TOP_K`` best candidates (at
    least 45 degrees apart) get a short nlopt LN_BOBYQA run (bounded,
    derivative-free) at sigma 12 mm, the best two a longer one; the winner is
    refined at 5 mm, then at 2 mm (restarted while it runs out of
    evaluations), then with the per-axis scale when asked.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import nlopt
import numpy as np

from prior import GroomfitError
from prior.head import TemplateHead, template_head
from recon.align.costs import AlignmentCost, LandmarkTerm, PointsTerm, SilhouetteTerm
from recon.align.start import (
    diverse,
    rodrigues,
    rotation_candidates,
    silhouette_init,
    umeyama,
    up_from_cameras,
)
from recon.align.template import LANDMARK_NAMES, HeadTemplate, head_template
from recon.align.transform import HeadAlignment
from recon.camera import Camera

__all__ = ["MIN_POINTS", "SCALE_RANGE", "align_head", "align_once"]

MIN_POINTS = 20
_MAX_POINTS = 4000  # more are subsampled (seeded)
_COARSE_POINTS = 400  # points used to score the rotation search
# m (template frame): search and coarse refinement, middle stage, fine stages (the
# fine one suits SfM noise ~1 mm in the template's scale and masks of ~2 mm pixels)
_SIGMAS = (0.012, 0.005, 0.002)
_TOP_K = 6
SCALE_RANGE = 2.0  # the solved scale stays within x/÷ this of the initial guess
_UNIT = 0.1  # translation parameter unit: decimetres of the template frame
_LOWER = np.array([-0.7, -0.7, -0.7, -0.5, -1.5, -1.5, -1.5, -0.2, -0.2])
_STEP = np.array([0.08, 0.08, 0.08, 0.05, 0.15, 0.15, 0.15, 0.02, 0.02])
_RESTARTS = 4  # searches from differently subsampled cues; the lowest cost wins


@dataclass
class _Pose:
    """The pose parameters are offsets from this pose (see the module docstring)."""

    R: np.ndarray
    s: float
    t: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.ones(3))

    def decode(self, x: np.ndarray):
        """Parameters ``(7,)`` or ``(9,)`` -> ``(R, s, t, D)``."""
        R = self.R @ rodrigues(x[:3])
        s = self.s * float(np.exp(x[3]))
        t = self.t + self.s * _UNIT * x[4:7]
        D = self.D * np.exp([x[7], x[8], -x[7] - x[8]]) if len(x) > 7 else self.D
        return R, s, t, D

    def rebase(self, x: np.ndarray) -> _Pose:
        """The pose of parameters ``x``, as a new base."""
        return _Pose(*self.decode(x))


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


@dataclass
class _Cues:
    """The checked input of one search."""

    cost: AlignmentCost
    cameras: list[Camera]
    masks: list[np.ndarray] | None
    landmark_names: list[str]
    landmark_points: np.ndarray | None


def _cues(points, masks, cameras, landmarks, hair_masks, tmpl: HeadTemplate, rng) -> _Cues:
    """Check the cues and build their cost terms (``rng`` subsamples points and
    picks outline pixels, in that order)."""
    terms: dict[str, object] = {}
    coarse_points = None
    if points is not None:
        p = _check_points(points)
        if len(p) > _MAX_POINTS:
            p = p[np.sort(rng.choice(len(p), size=_MAX_POINTS, replace=False))]
        terms["points"] = PointsTerm(p, tmpl)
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
            terms["silhouettes"] = SilhouetteTerm(
                masks,
                cameras,
                tmpl,
                rng,
                coverage=points is None or hair_masks is not None,
                hair_masks=hair_masks,
            )
    lm_names: list[str] = []
    lm_points = None
    if landmarks:
        lm_names, lm_points = _check_landmarks(landmarks)
        terms["landmarks"] = LandmarkTerm(lm_names, lm_points, tmpl)
    if not terms:
        raise GroomfitError(
            "align_head: nothing to align to: give points, masks with cameras, or landmarks"
        )
    if set(terms) == {"landmarks"} and len(lm_names) < 3:
        raise GroomfitError(f"align_head: landmarks alone need at least 3, got {len(lm_names)}")
    return _Cues(AlignmentCost(terms, coarse_points), cameras, masks, lm_names, lm_points)


def _up(up, cameras: list[Camera]) -> np.ndarray | None:
    """The checked unit ``up (3,)``, else the cameras' (:func:`up_from_cameras`)."""
    if up is None:
        return up_from_cameras(cameras)
    up = np.asarray(up, dtype=np.float64).reshape(-1)
    if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) < 1e-12:
        raise GroomfitError("align_head: up must be 3 finite numbers, not all zero")
    return up / np.linalg.norm(up)


def _starts(cues: _Cues, tmpl: HeadTemplate, up) -> tuple[list[_Pose], str, float]:
    """The refinement's start poses (best first), the initialisation's name and
    the reference scale that bounds the solved one."""
    if len(cues.landmark_names) >= 3:
        lm_points = cues.landmark_points
        src = np.stack([tmpl.landmarks[n] for n in cues.landmark_names])
        centred = lm_points - lm_points.mean(axis=0)
        sv = np.linalg.svd(centred, compute_uv=False)
        if sv[1] <= 1e-3 * sv[0]:
            raise GroomfitError("align_head: the landmarks are collinear")
        R, s, t = umeyama(src, lm_points)
        if not s > 0:
            raise GroomfitError("align_head: the landmarks give a degenerate transform")
        return [_Pose(R, s, t)], "umeyama", s
    coarse_points = cues.cost.coarse_points
    terms = cues.cost.terms
    if coarse_points is not None:
        centre = np.median(coarse_points, axis=0)
        spread = float(np.median(np.linalg.norm(coarse_points - centre, axis=1)))
        s0, refs = spread / tmpl.spread, (tmpl.visible_centre, tmpl.centre)
    else:
        centre, s0 = silhouette_init(cues.masks, cues.cameras, tmpl)
        refs = (tmpl.centre,)
    scored = []
    for R in rotation_candidates(up):
        for k in (0.8, 1.0, 1.25):
            for ref in refs:
                base = _Pose(R, s0 * k, centre - s0 * k * R @ ref)
                args = (base.R, base.s, base.t, np.ones(3))
                if coarse_points is not None:
                    c = terms["points"](*args, _SIGMAS[0], coarse_points)
                else:
                    c = terms["silhouettes"](*args, _SIGMAS[0], coarse=True)
                scored.append((c, len(scored), base))
    scored.sort(key=lambda e: (e[0], e[1]))
    return diverse([b for _, _, b in scored], _TOP_K), "search", s0


def _refine(
    cost: AlignmentCost, starts: list[_Pose], s_ref: float, per_axis_scale: bool
) -> tuple[_Pose, float]:
    """The refined best of ``starts`` and its final cost (see the module docstring)."""

    # The scale stays within SCALE_RANGE of the initial guess over all the
    # refinements together: each run rebases, and without a total bound the
    # runs compound towards a degenerate minimum (a head tens of times too big,
    # all points shrunk onto one patch of its surface, at a *lower* cost).
    def scale_bounds(b: _Pose) -> tuple[float, float]:
        return (np.log(s_ref / SCALE_RANGE / b.s), np.log(s_ref * SCALE_RANGE / b.s))

    # a short run from each start, then the best two continue (successive
    # halving); the best again at narrowing sigmas
    def coarse(b: _Pose, maxeval: int) -> tuple[_Pose, float]:
        x, c, _ = _bobyqa(
            lambda x: cost(*b.decode(x), _SIGMAS[0], coarse=True), np.zeros(7), maxeval, 1e-3,
            scale_bounds(b),
        )  # fmt: skip
        return b.rebase(x), c

    runs = sorted((coarse(b, 60) for b in starts), key=lambda e: e[1])
    runs = sorted((coarse(b, 120) for b, _ in runs[:2]), key=lambda e: e[1])
    base = runs[0][0]
    x, _, _ = _bobyqa(
        lambda x: cost(*base.decode(x), _SIGMAS[1]), np.zeros(7), 200, 1e-4, scale_bounds(base)
    )
    base = base.rebase(x)
    for n in (7, 9) if per_axis_scale else (7,):
        for _ in range(3):  # restart around the result while evaluations run out
            x, value, done = _bobyqa(
                lambda x, b=base: cost(*b.decode(x), _SIGMAS[2]), np.zeros(n), 400, 1e-6,
                scale_bounds(base),
            )  # fmt: skip
            base = base.rebase(x)
            if done:
                break
    return base, value


def align_once(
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
    """One search for the template -> capture transform (:func:`align_head`
    keeps the best of several).

    Args:
        points: ``(N, 3)`` sparse SfM points (capture frame), ``N >= 20``; hair,
            background and noise allowed.
        masks: per-view foreground masks ``(H, W)`` (bool, or numbers > 0.5 for
            foreground) of the whole head + hair, one per camera.
        cameras: the views of ``masks`` (capture frame). Without masks they only
            provide the ``up`` hint.
        landmarks: ``{name: (3,)}`` capture-frame points, names from
            :data:`recon.align.LANDMARK_NAMES`; 3 or more give the closed-form
            initialisation.
        hair_masks: optional per-view hair masks like ``masks``: outline pixels
            within 2 px of hair are not asked to touch the head (and the outline
            term is then used next to points too).
        up: optional ``(3,)`` capture-frame up direction (overrides the cameras').
        per_axis_scale: also solve a head-frame per-axis scale (product 1).
        seed: seeds the subsampling of points and outline pixels.
        head: the template head (default :func:`prior.head.template_head`).

    Returns:
        :class:`~recon.align.transform.HeadAlignment`.

    Raises:
        GroomfitError: no usable input, too few or non-finite points, masks
            without matching cameras or empty, unknown, too few (alone) or
            collinear landmarks, bad ``up``.
    """
    tmpl = head_template(head or template_head())
    rng = np.random.default_rng(seed)
    nlopt.srand(int(seed))
    cues = _cues(points, masks, cameras, landmarks, hair_masks, tmpl, rng)
    starts, init, s_ref = _starts(cues, tmpl, _up(up, cues.cameras))
    pose, value = _refine(cues.cost, starts, s_ref, per_axis_scale)
    matrix = np.eye(4)
    matrix[:3, :3] = pose.s * pose.R
    matrix[:3, 3] = pose.t
    return HeadAlignment(matrix, float(pose.s), pose.D, float(value), f"{cues.cost.cues}/{init}")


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

    The arguments are those of :func:`align_once`, which this runs from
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
        a = align_once(seed=seed + k, **kwargs)
        if best is None or a.cost < best.cost:
            best = a
    return best
