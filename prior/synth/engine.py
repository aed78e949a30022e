"""The strand growth engine behind every synthetic groom recipe.

A recipe (see :mod:`prior.synth.recipes`) turns its parameters into a
:class:`Style`; :func:`grow` turns a style and a root set into strands in
three passes:

1. **Centre-lines.** Each strand leaves the scalp between its normal and
   the style's comb direction (``lift``), is steered along the comb direction
   near the root, bends under gravity further out, and slides over the head:
   a point that comes closer to the head than the strand's clearance is
   pushed out along the SDF gradient. Optional attractors gather strands into
   a ponytail or a bun; optional cut surfaces trim the tips (bobs, fringes).
2. **Clumps.** Strands are pulled towards the centre-line of their clump
   (clump centres are a jittered grid in scalp UV), more towards the tip.
3. **Detail** on a finer polyline, in a rotation-minimising frame of the
   centre-line: waves (planar), curls (a helix whose radius and pitch vary
   along the strand, phase shared within a clump), frizz; then a final
   collision pass and arc-length resampling to 100 points.

Every random number is drawn from :mod:`prior.synth.noise` keyed by the
root's UV, so any root set of the same (style, seed) is consistent.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from prior.head import TemplateHead
from prior.strands import NUM_POINTS, resample_polylines
from prior.synth.noise import hash_normal, hash_uniform, uv_keys

DOWN = np.array([0.0, -1.0, 0.0])
ROOT_OFFSET = 2e-4  # roots sit this far (m) above the scalp so they are never inside the head


@dataclass
class Roots:
    """Strand roots on the scalp: ``positions (R, 3)``, ``normals (R, 3)``, ``uv (R, 2)``."""

    positions: np.ndarray
    normals: np.ndarray
    uv: np.ndarray

    def __len__(self) -> int:
        return len(self.positions)

    def subset(self, mask: np.ndarray) -> Roots:
        return Roots(self.positions[mask], self.normals[mask], self.uv[mask])


@dataclass
class Attractor:
    """Gathers strands at ``point`` (a ponytail's tie or a bun's centre).

    ``kind`` is ``"tail"`` (strands then hang in a bundle of ``radius`` around
    a vertical axis through the point) or ``"bun"`` (strands then coil around
    the point in a spiral of up to ``radius``).
    """

    point: tuple[float, float, float]
    kind: str = "tail"
    radius: float = 0.02
    pull: float = 80.0  # steering towards the point, 1/m
    gather: float = 0.015  # distance (m) at which a strand counts as arrived


@dataclass
class Style:
    """Everything the engine needs to grow one hairstyle (metres, radians).

    The callables take :class:`Roots` (``cut`` takes centre-line points
    ``(R, K, 3)``) and return per-root arrays.
    """

    length: Callable[[Roots], np.ndarray]  # (R,) centre-line length
    comb: Callable[[Roots], np.ndarray]  # (R, 3) comb direction (projected on the scalp)
    bald: Callable[[Roots], np.ndarray] | None = None  # (R,) True where bald
    cut: Callable[[np.ndarray], np.ndarray] | None = None  # (R, K) True past the cut
    lift: float = 0.3  # 0 = leaves along the scalp, 1 = along the normal
    comb_strength: float = 30.0  # steering towards the comb direction, 1/m
    comb_length: float = 0.06  # distance over which combing fades, m
    gravity: float = 18.0  # bending towards -y, 1/m
    stiff_length: float = 0.03  # gravity ramps in over this distance from the root, m
    clearance: float = 0.003  # distance kept from the head, m
    volume: float = 0.012  # extra clearance for the highest roots (layering), m
    radial_centre: tuple[float, float, float] | None = None  # grow away from this point (afro)
    radial_strength: float = 0.0  # steering away from radial_centre, 1/m
    face_clear: float = 80.0  # steering sideways out of the space in front of the face, 1/m
    attractor: Attractor | None = None
    jitter: float = 0.15  # random tilt of the root direction, rad
    root_ramp: float = 0.5  # clearance per metre of strand near the root (how flat roots may leave)
    wave_amplitude: float = 0.0
    wave_period: float = 0.08
    curl_radius: float = 0.0
    curl_pitch: float = 0.02  # centre-line length per turn, m
    curl_start: float = 0.02  # curls reach full radius this far from the root, m
    curl_growth: float = 0.0  # relative radius change from root to tip
    pitch_growth: float = 0.0  # relative pitch change from root to tip
    clump_size: float = 0.0  # UV spacing of clump centres; 0 = no clumps
    clump_strength: float = 0.0  # 0..1, how far tips move to their clump centre
    frizz: float = 0.0  # typical random deviation at the tip, m
    variation: float = 0.15  # per-strand relative spread of curl radius, pitch, wave


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _tangent(v: np.ndarray, n: np.ndarray, fallback: np.ndarray = DOWN) -> np.ndarray:
    """``v`` projected on the planes of normals ``n``, unit length."""
    t = v - (v * n).sum(-1, keepdims=True) * n
    small = np.linalg.norm(t, axis=-1) < 1e-6
    if small.any():
        f = np.broadcast_to(fallback, v.shape)[small]
        t[small] = f - (f * n[small]).sum(-1, keepdims=True) * n[small]
    return _normalize(t)


class Collider:
    """Pushes points out of the head to a clearance, using the head SDF."""

    def __init__(self, head: TemplateHead) -> None:
        self.sdf = head.sdf
        # Outside the SDF box every point is farther from the head than the
        # box margin (4 cm), far beyond any clearance: skip those quickly.
        self.lo = head.sdf.origin.numpy().astype(np.float64)
        self.hi = head.sdf.upper.numpy().astype(np.float64)

    def push(self, points: np.ndarray, clearance: np.ndarray) -> np.ndarray:
        """Points ``(P, 3)`` moved along the SDF gradient to ``>= clearance (P,)``."""
        near = np.nonzero(((points > self.lo) & (points < self.hi)).all(axis=-1))[0]
        if len(near) == 0:
            return points
        p = torch.from_numpy(np.ascontiguousarray(points[near], dtype=np.float32))
        d = self.sdf(p).numpy()
        need = d < clearance[near]
        if not need.any():
            return points
        g = _normalize(self.sdf.gradient(p[torch.from_numpy(need)]).numpy().astype(np.float64))
        idx = near[need]
        out = np.array(points, dtype=np.float64, copy=True)
        out[idx] += (clearance[idx] - d[need])[:, None] * g
        return out


def _root_height(roots: Roots) -> np.ndarray:
    """0 at the nape .. 1 at the top of the head (for layering)."""
    return np.clip((roots.positions[:, 1] + 0.06) / 0.19, 0.0, 1.0)


def grow_centrelines(
    style: Style, roots: Roots, head: TemplateHead, seed: int, steps: int = NUM_POINTS
) -> np.ndarray:
    """Centre-lines ``(R, steps, 3)`` of a style on ``roots`` (pass 1)."""
    keys = uv_keys(roots.uv)
    n = roots.normals.astype(np.float64)
    length = np.maximum(np.asarray(style.length(roots), dtype=np.float64), 0.004)
    tangent = _tangent(np.asarray(style.comb(roots), dtype=np.float64), n)
    side = np.cross(n, tangent)
    jit = hash_normal(keys, seed, 11, 2) * style.jitter
    tangent = _normalize(tangent + jit[:, :1] * side + 0.3 * jit[:, 1:] * n)
    direction = _normalize(style.lift * n + (1.0 - style.lift) * tangent)
    if style.radial_centre is not None:
        radial0 = _normalize(roots.positions - np.asarray(style.radial_centre))
        direction = _normalize(direction + radial0)
    clearance = style.clearance + style.volume * _root_height(roots)
    collider = Collider(head)

    ds = length / (steps - 1)
    p = roots.positions.astype(np.float64) + ROOT_OFFSET * n
    out = np.empty((len(roots), steps, 3))
    out[:, 0] = p
    att = style.attractor
    arrived = np.zeros(len(roots), dtype=bool)
    arrive_step = np.full(len(roots), steps, dtype=np.int64)
    for k in range(1, steps):
        s = (k - 1) * ds  # distance travelled so far
        comb_w = style.comb_strength * np.exp(-s / style.comb_length)
        grav_w = style.gravity * s / (s + style.stiff_length)
        force = comb_w[:, None] * tangent
        if att is not None:
            to_t = np.asarray(att.point) - p
            dist = np.linalg.norm(to_t, axis=-1)
            newly = ~arrived & (dist < att.gather)
            arrive_step[newly] = k
            arrived |= newly
            force[~arrived] += att.pull * _normalize(to_t[~arrived])
            grav_w = np.where(arrived, style.gravity, 0.0)
            if att.kind == "tail":
                axis = np.asarray(att.point) + np.array([0.0, 0.0, -att.radius])
                off = p - axis
                off[:, 1] = 0.0
                excess = np.maximum(np.linalg.norm(off, axis=-1) - att.radius, 0.0)
                force[arrived] -= 3000.0 * (excess[:, None] * _normalize(off))[arrived]
        force = force + grav_w[:, None] * DOWN
        if style.radial_centre is not None:
            radial = _normalize(p - np.asarray(style.radial_centre))
            force = force + style.radial_strength * radial
        if style.face_clear > 0:
            in_face = (p[:, 2] > 0.02) & (np.abs(p[:, 0]) < 0.09) & (p[:, 1] < 0.07)
            in_face &= p[:, 1] > -0.16
            side = np.where(p[:, 0] >= 0, 1.0, -1.0)
            force[in_face, 0] += style.face_clear * side[in_face]
            force[in_face, 2] -= 0.5 * style.face_clear
        direction = _normalize(direction + ds[:, None] * force)
        nxt = p + ds[:, None] * direction
        ramp = np.minimum(clearance, (k * ds) * style.root_ramp)  # no clearance jump at the root
        nxt = collider.push(nxt, ramp)
        step = nxt - p
        direction = _normalize(step)
        p = p + ds[:, None] * direction
        out[:, k] = p
    if att is not None and att.kind == "bun":
        out = _coil_into_bun(out, arrive_step, att, keys, seed)
    if style.cut is not None:
        out = _apply_cut(out, style.cut(out))
    return out


def _coil_into_bun(
    lines: np.ndarray, arrive: np.ndarray, att: Attractor, keys: np.ndarray, seed: int
) -> np.ndarray:
    """Replace each strand after it reaches the bun centre by a spiral around it."""
    centre = np.asarray(att.point)
    axis = _normalize(centre - np.array([0.0, 0.02, 0.0]))  # out of the head
    e1 = _normalize(np.cross(axis, [1.0, 0.0, 0.0]))
    e2 = np.cross(axis, e1)
    steps = lines.shape[1]
    seg = np.linalg.norm(np.diff(lines, axis=1), axis=-1).mean(axis=1)  # step length
    u = hash_uniform(keys, seed, 23, 3)
    out = lines.copy()
    for i in np.nonzero(arrive < steps)[0]:
        k0 = arrive[i]
        m = steps - k0
        arc = seg[i] * np.arange(1, m + 1)
        r0 = att.radius * (0.3 + 0.3 * u[i, 0])
        grow_r = att.radius * (0.4 + 0.3 * u[i, 1])
        r = r0 + grow_r * arc / max(arc[-1], 1e-9)
        theta = 2 * np.pi * u[i, 2] + np.cumsum(seg[i] / r)
        h = 0.004 + 0.01 * (r - r0) / att.radius
        out[i, k0:] = (
            centre
            + h[:, None] * axis
            + r[:, None] * (np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2)
        )
    return out


def _apply_cut(lines: np.ndarray, past: np.ndarray) -> np.ndarray:
    """Trim each centre-line at its first point past the cut; resample to the same count."""
    steps = lines.shape[1]
    past = past.copy()
    past[:, :3] = False  # every strand keeps a stub
    first = np.where(past.any(axis=1), past.argmax(axis=1), steps)
    counts = np.maximum(first, 3)
    keep = np.arange(steps)[None, :] < counts[:, None]
    pts, _ = resample_polylines(lines[keep], counts, steps)
    return pts


def _clump_centres(style: Style, seed: int) -> np.ndarray:
    """``(C, 2)`` clump centre UVs: a jittered grid of spacing ``clump_size``."""
    h = style.clump_size
    g = np.arange(h / 2, 1.0, h)
    uu, vv = np.meshgrid(g, g)
    centres = np.stack([uu.ravel(), vv.ravel()], -1)
    rng = np.random.default_rng([seed, 31])
    return np.clip(centres + rng.uniform(-0.35 * h, 0.35 * h, centres.shape), 0.0, 1.0)


def _rotation_minimising_frames(lines: np.ndarray, normals: np.ndarray):
    """Tangents ``t`` and frame vectors ``r`` ``(R, M, 3)`` (double reflection,
    Wang et al. 2008); ``r`` starts perpendicular to the root normal."""
    t = np.diff(lines, axis=1)
    t = _normalize(np.concatenate([t, t[:, -1:]], axis=1))
    ref = np.where(
        (np.abs((t[:, 0] * normals).sum(-1)) < 0.95)[:, None], normals, [[1.0, 0.0, 0.0]]
    )
    r = np.empty_like(t)
    r[:, 0] = _normalize(np.cross(t[:, 0], ref))
    for i in range(lines.shape[1] - 1):
        v1 = lines[:, i + 1] - lines[:, i]
        c1 = np.maximum((v1 * v1).sum(-1, keepdims=True), 1e-20)
        r_l = r[:, i] - (2 / c1) * (v1 * r[:, i]).sum(-1, keepdims=True) * v1
        t_l = t[:, i] - (2 / c1) * (v1 * t[:, i]).sum(-1, keepdims=True) * v1
        v2 = t[:, i + 1] - t_l
        c2 = (v2 * v2).sum(-1, keepdims=True)
        refl = r_l - (2 / np.maximum(c2, 1e-20)) * (v2 * r_l).sum(-1, keepdims=True) * v2
        r[:, i + 1] = _normalize(np.where(c2 > 1e-12, refl, r_l))
    return t, r


def add_detail(
    style: Style,
    lines: np.ndarray,
    roots: Roots,
    phase_keys: np.ndarray,
    head: TemplateHead,
    seed: int,
    fine: int = 200,
) -> np.ndarray:
    """Waves, curls and frizz on centre-lines ``(R, K, 3)`` -> strands ``(R, 100, 3)`` (pass 3)."""
    counts = np.full(len(lines), lines.shape[1])
    # Frames on the centre-line, carried to the fine polyline by the same
    # arc-length interpolation, then re-orthogonalised.
    _, r_coarse = _rotation_minimising_frames(lines, roots.normals.astype(np.float64))
    x, r = resample_polylines(lines.reshape(-1, 3), counts, fine, r_coarse.reshape(-1, 3))
    seg = np.linalg.norm(np.diff(x, axis=1), axis=-1)
    s = np.concatenate([np.zeros((len(x), 1)), np.cumsum(seg, axis=1)], axis=1)  # (R, M)
    total = np.maximum(s[:, -1:], 1e-9)
    frac = s / total
    t = np.diff(x, axis=1)
    t = _normalize(np.concatenate([t, t[:, -1:]], axis=1))
    r = _normalize(r - (r * t).sum(-1, keepdims=True) * t)
    b = np.cross(t, r)
    keys = uv_keys(roots.uv)
    var = 1.0 + style.variation * np.clip(hash_normal(keys, seed, 41, 3), -2.5, 2.5)
    offset = np.zeros_like(x)
    if style.wave_amplitude > 0:
        phase = 2 * np.pi * hash_uniform(phase_keys, seed, 43)[:, :1]
        amp = style.wave_amplitude * var[:, :1] * np.clip(s / 0.03, 0, 1)
        period = style.wave_period * var[:, 1:2]
        offset += (amp * np.sin(2 * np.pi * s / period + phase))[..., None] * r
    if style.curl_radius > 0:
        phase = 2 * np.pi * hash_uniform(phase_keys, seed, 47)[:, :1]
        ramp = np.clip(s / max(style.curl_start, 1e-6), 0, 1)
        ramp = ramp * ramp * (3 - 2 * ramp)
        radius = style.curl_radius * var[:, 2:3] * (1 + style.curl_growth * (frac - 0.5)) * ramp
        pitch = style.curl_pitch * var[:, 1:2] * (1 + style.pitch_growth * (frac - 0.5))
        dphi = 2 * np.pi * np.diff(s, axis=1, prepend=0.0) / np.maximum(pitch, 1e-4)
        phi = phase + np.cumsum(dphi, axis=1)
        offset += radius[..., None] * (np.cos(phi)[..., None] * r + np.sin(phi)[..., None] * b)
    if style.frizz > 0:
        u = hash_uniform(keys, seed, 53, 9)
        wild = -np.log(np.maximum(u[:, 0:1], 1e-9))  # exponential: a few flyaways
        for m in range(2):
            freq = 1.0 + 5.0 * u[:, 1 + m : 2 + m]
            ph = 2 * np.pi * u[:, 3 + m : 4 + m]
            dirs = (
                np.cos(2 * np.pi * u[:, 5 + m : 6 + m])[..., None] * r
                + np.sin(2 * np.pi * u[:, 5 + m : 6 + m])[..., None] * b
            )
            wave = np.sin(2 * np.pi * freq * frac + ph) - np.sin(ph)
            offset += (style.frizz * wild * frac**1.5 * wave)[..., None] * dirs * 0.7
    y = x + offset
    clearance = np.minimum(style.clearance, style.root_ramp * s).reshape(-1)
    collider = Collider(head)
    y = y.reshape(-1, 3)
    for _ in range(2):  # a second pass catches points pushed into a neighbouring fold
        y = collider.push(y, clearance)
    y = y.reshape(x.shape)
    y[:, 0] = x[:, 0]
    pts, _ = resample_polylines(y.reshape(-1, 3), np.full(len(y), fine), NUM_POINTS)
    return pts


def grow(
    style: Style,
    roots: Roots,
    head: TemplateHead,
    seed: int,
    chunk: int = 6000,
) -> np.ndarray:
    """Strands ``(R, 100, 3)`` (metres) of ``style`` on ``roots``."""
    if len(roots) == 0:
        return np.zeros((0, NUM_POINTS, 3))
    lines = grow_centrelines(style, roots, head, seed)
    phase_keys = uv_keys(roots.uv)
    if style.clump_size > 0 and style.clump_strength > 0:
        centres = _clump_centres(style, seed)
        pos, nrm, _ = head.scalp_points(centres)
        valid = np.linalg.norm(pos, axis=-1) > 0  # inside the UV disc
        centres, pos, nrm = centres[valid], pos[valid], nrm[valid]
        croots = Roots(pos, nrm, centres)
        clines = grow_centrelines(style, croots, head, seed)
        du = roots.uv[:, None, :] - centres[None, :, :]
        nearest = np.argmin((du * du).sum(-1), axis=1)
        frac = np.linspace(0.0, 1.0, lines.shape[1])[None, :, None]
        w = style.clump_strength * frac**1.5
        target = clines[nearest] + (lines[:, :1] - clines[nearest][:, :1]) * (1 - frac)
        lines = lines + w * (target - lines)
        phase_keys = uv_keys(centres[nearest])  # curls in phase within a clump
    out = np.empty((len(roots), NUM_POINTS, 3))
    for s in range(0, len(roots), chunk):
        sl = slice(s, s + chunk)
        out[sl] = add_detail(style, lines[sl], roots.subset(sl), phase_keys[sl], head, seed)
    return out
