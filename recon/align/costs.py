"""The alignment cost terms; every residual is in metres of the template frame,
so the costs do not depend on the capture's scale.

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
:func:`recon.align.template.template_landmarks`; mean squared residual over
``sigma`` = 1 cm when they are the only cue, 3 cm next to other cues (they
then keep the pose in the right basin but do not pull it off the surface
fit: user clicks and the template's anatomy disagree by ~1 cm on real
people).

A pose is ``(R (3, 3), s, t (3,), D (3,))`` as in :mod:`recon.align.transform`.
"""

from __future__ import annotations

import cv2
import numpy as np

from prior import GroomfitError
from recon.align.template import HeadTemplate
from recon.camera import Camera

__all__ = ["AlignmentCost", "LandmarkTerm", "PointsTerm", "SilhouetteTerm"]

_LANDMARK_SIGMA = 0.01  # m: landmarks alone (the value only matters for `cost`)
_LANDMARK_SIGMA_WEAK = 0.03  # m: next to points/silhouettes, landmarks only hold the pose
# near the right basin (clicks and template landmarks disagree by ~1 cm on real people)
_OUTLINE_RAYS = 64  # outline pixels per view
_CONTAIN_WEIGHT = 3.0  # silhouettes: head outside the foreground vs outline not reached


def _to_template(p: np.ndarray, R, s, t, D) -> np.ndarray:
    return ((p - t) @ R) / s / D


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


class PointsTerm:
    def __init__(self, points: np.ndarray, tmpl: HeadTemplate) -> None:
        self.points = points
        self.tmpl = tmpl

    def __call__(self, R, s, t, D, sigma: float, points: np.ndarray | None = None) -> float:
        p = self.points if points is None else points
        d = self.tmpl.sdf(_to_template(p, R, s, t, D))
        return float(_asymmetric(d, sigma).mean())


class LandmarkTerm:
    def __init__(self, names: list[str], capture: np.ndarray, tmpl: HeadTemplate) -> None:
        self.capture = capture  # (L, 3)
        self.template = np.stack([tmpl.landmarks[n] for n in names])  # (L, 3)

    def __call__(self, R, s, t, D, sigma: float) -> float:
        mapped = s * (self.template * D) @ R.T + t
        r = np.linalg.norm(mapped - self.capture, axis=1) / s / sigma
        return float((r * r).mean())


class SilhouetteTerm:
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
        tmpl: HeadTemplate,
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


class AlignmentCost:
    """The sum of the cue terms of one search.

    Args:
        terms: ``{"points": PointsTerm, "silhouettes": SilhouetteTerm,
            "landmarks": LandmarkTerm}``, any non-empty subset, in that order.
        coarse_points: ``(C, 3)`` subset of the points scored when ``coarse``, or None.
    """

    def __init__(self, terms: dict, coarse_points: np.ndarray | None) -> None:
        self.terms = terms
        self.coarse_points = coarse_points

    @property
    def cues(self) -> str:
        """The cue names joined by ``+`` (``points+silhouettes`` ...)."""
        return "+".join(k for k in ("points", "silhouettes", "landmarks") if k in self.terms)

    def __call__(self, R, s, t, D, sigma: float, coarse: bool = False) -> float:
        """Cost of the pose at robust scale ``sigma`` (m); ``coarse`` scores fewer
        points, head samples and outline rays."""
        c = 0.0
        for name, term in self.terms.items():
            if name == "points":
                c += term(R, s, t, D, sigma, self.coarse_points if coarse else None)
            elif name == "silhouettes":
                c += term(R, s, t, D, sigma, coarse=coarse)
            else:
                weak = len(self.terms) > 1
                c += term(R, s, t, D, _LANDMARK_SIGMA_WEAK if weak else _LANDMARK_SIGMA)
        return c
