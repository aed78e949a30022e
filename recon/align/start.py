"""Where the alignment search starts: rotations, the up direction, closed-form
and mask-based initial poses.

The rotation set is 12 yaws (30 degree steps) x 3 pitches (-20, 0, 20
degrees) about an ``up`` direction when one is known, else 12 yaws about each
of 30 up directions spread evenly over the sphere (any SfM frame). ``up``
comes from the argument, else from the cameras: photos are taken upright, so
the cameras' image x axes are horizontal and their image-down axes point down
on average (:func:`up_from_cameras`). The mean camera *centre* is not used:
rings are often complete (no hint), and partial rings mostly face the
subject, which would contradict any "the face is not there" rule.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from prior import GroomfitError
from recon.align.template import HeadTemplate
from recon.camera import Camera

__all__ = [
    "diverse",
    "rodrigues",
    "rotation_candidates",
    "silhouette_init",
    "umeyama",
    "up_from_cameras",
]


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of the rotation vector ``w (3,)`` (radians)."""
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3)
    k = w / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def _rot_y(deg: float) -> np.ndarray:
    return rodrigues(np.array([0.0, np.radians(deg), 0.0]))


def _rot_x(deg: float) -> np.ndarray:
    return rodrigues(np.array([np.radians(deg), 0.0, 0.0]))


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
        return rodrigues(np.pi * perp / np.linalg.norm(perp))
    return rodrigues(axis / np.linalg.norm(axis) * np.arccos(c))


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), z, r * np.sin(phi)], axis=1)  # (n, 3), "z" on y


def rotation_candidates(up: np.ndarray | None) -> list[np.ndarray]:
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


def diverse(bases: list, k: int, min_deg: float = 45.0) -> list:
    """The first ``k`` of ``bases`` (poses with a rotation ``.R``, best first) whose rotations differ by more
    than ``min_deg`` from every one picked before (so that the refinement does
    not spend all its starts in one basin); topped up in order if too few."""
    picked: list = []
    cos_min = np.cos(np.radians(min_deg))
    for b in bases:
        if all((np.trace(b.R.T @ p.R) - 1) / 2 < cos_min for p in picked):
            picked.append(b)
            if len(picked) == k:
                return picked
    rest = [b for b in bases if not any(b is p for p in picked)]
    return picked + rest[: k - len(picked)]


def silhouette_init(
    masks: Sequence[np.ndarray], cameras: Sequence[Camera], tmpl: HeadTemplate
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
