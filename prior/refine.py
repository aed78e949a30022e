"""Heuristic refinement of dense strands (paper Sec. 3.5 and Appendix C).

Each step is a pure function on ``(N, 100, 3)`` strand tensors (metres, root
first) that takes a seed or a ``torch.Generator``; :func:`refine` chains them
for :class:`Strands`:

1. :func:`frequency_noise` -- perturb the 459-value frequency code
   (:mod:`prior.freq_code`), roots fixed: regular (0) to messy grooms.
2. :func:`form_wisps` -- k-means wisps + Eq. 7 (skipped when w = 0 or s = 0).
3. :func:`duplicate` -- every strand ``duplicates`` times (copy 0 is the
   strand itself), roots jittered within their dense texel, small frequency
   variations: 25K -> ~150K strands.
4. :func:`correct_penetration` -- Appendix C (k = 20, delta = 0.9), then the
   strands still inside the head are removed.

Order: the paper corrects penetrations first; here it runs last, so that
the penetrations that noise, wisps and duplication introduce are corrected
too and the written groom is clean (it costs a few seconds at 150K).

Penetration metric (:func:`penetration_permille`)
    The paper's Table 4 "rate" is the per mille of hairs that penetrate the
    head. groomfit reports per mille of *strand vertices* with head SDF < 0
    (``per="vertex"``, the default) and, with ``per="strand"``, per mille
    of strands with at least one such vertex (the paper's hair count). Roots
    (point 0) are not counted: they sit on the scalp by construction, closer
    to it (0.2 mm) than the 4 mm SDF grid's trilinear error.

Defaults (:class:`RefineConfig`; the paper gives no values, Fig. 11/18 only
show that the parameters span regular to messy and loose to clumpy)
    noise 0.05 (relative amplitude / phase noise: mild variation, still
    "regular"), 150 wisps with stickiness 0.15 (visible clumps in the
    lengths beyond l-bar, roots untouched), 6 duplicates with variation 0.02
    and root jitter over the whole texel, penetration correction on.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from prior import GroomfitError
from prior import freq_code as fc
from prior.head import DENSE_RES, TemplateHead, template_head
from prior.sdf import SDFGrid
from prior.strands import NUM_POINTS, Strands

L_BAR = 0.05
"""Eq. 7's l-bar: wisp deformation ramps up over the first 5 cm from the root."""

PENETRATION_K = 20
PENETRATION_DELTA = 0.9
CLEARANCE = 5e-4
"""A vertex pushed out of the head is placed this far (m) outside it."""


def _generator(seed: int | torch.Generator, stage: int) -> torch.Generator:
    """A generator per refinement stage, so that one stage's parameters do not
    change another stage's random draws."""
    if isinstance(seed, torch.Generator):
        return seed
    return torch.Generator().manual_seed(int(seed) * 1009 + stage)


@contextmanager
def _one_thread():
    """Run a loop of many small tensor ops on one intra-op thread (restored after):
    each op is far too small to gain from a second thread, and on a busy machine
    every op would wait for the descheduled one (measured: 20x slower on 2 shared cores)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _check(points: torch.Tensor) -> torch.Tensor:
    if (
        not isinstance(points, torch.Tensor)
        or points.ndim != 3
        or points.shape[1:]
        != (
            NUM_POINTS,
            3,
        )
    ):
        shape = tuple(points.shape) if hasattr(points, "shape") else type(points).__name__
        raise ValueError(f"strands must be (N, {NUM_POINTS}, 3), got {shape}")
    return points


class _InsideSDF:
    """The head SDF for inside tests and push-outs: :class:`SDFGrid`'s trilinear
    field, sampled without its outside-the-grid extension (there the border
    value, positive: the grid has a margin around the head). Twice as fast on
    the many calls of the penetration traversal."""

    def __init__(self, grid: SDFGrid) -> None:
        self.vol = grid.values.permute(2, 1, 0).contiguous()[None, None].float()
        self.origin = grid.origin.float()
        self.scale = 2.0 / (grid.upper.float() - self.origin)

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        g = (points.float() - self.origin) * self.scale - 1.0
        out = torch.nn.functional.grid_sample(
            self.vol, g.reshape(1, -1, 1, 1, 3), mode="bilinear", padding_mode="border",
            align_corners=True,
        )  # fmt: skip
        return out.reshape(points.shape[:-1])

    def gradient(self, points: torch.Tensor) -> torch.Tensor:
        with torch.enable_grad():
            p = points.detach().float().requires_grad_(True)
            (g,) = torch.autograd.grad(self(p).sum(), p)
        return g


def _sdf(head: TemplateHead | SDFGrid | _InsideSDF | None) -> _InsideSDF:
    if isinstance(head, _InsideSDF):
        return head
    return _InsideSDF(head if isinstance(head, SDFGrid) else (head or template_head()).sdf)


# --------------------------------------------------------------------------- metric


def inside_vertices(
    points: torch.Tensor, head: TemplateHead | SDFGrid | None = None
) -> torch.Tensor:
    """``(N, 99)`` bool: vertices 1..99 of strands ``(N, 100, 3)`` with head SDF < 0."""
    sdf = _sdf(head)
    if points.shape[0] == 0:
        return torch.zeros(0, points.shape[1] - 1, dtype=torch.bool)
    return torch.cat([sdf(c[:, 1:]) < 0 for c in torch.split(points.detach(), 16384)])


def penetration_permille(
    strands: Strands | torch.Tensor, head: TemplateHead | SDFGrid | None = None, per: str = "vertex"
) -> float:
    """Per mille of strand vertices (1..99; roots excluded) inside the head (SDF < 0).

    Args:
        strands: :class:`Strands` or ``(N, 100, 3)`` metres.
        head: the template head or an :class:`SDFGrid` (default: the shared head).
        per: ``"vertex"`` (default) or ``"strand"`` (per mille of strands with
            any vertex inside: the paper's Table 4 count).

    Returns:
        0.0 for an empty groom.
    """
    if per not in ("vertex", "strand"):
        raise ValueError("per must be 'vertex' or 'strand'")
    pts = strands.points if isinstance(strands, Strands) else strands
    return _permille(inside_vertices(pts, head))[per]


def _permille(inside: torch.Tensor) -> dict[str, float]:
    if inside.shape[0] == 0:
        return {"vertex": 0.0, "strand": 0.0}
    return {
        "vertex": float(inside.float().mean()) * 1000.0,
        "strand": float(inside.any(1).float().mean()) * 1000.0,
    }


# --------------------------------------------------------------------------- penetration


def _rotate(v: torch.Tensor, axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues: ``v (..., 3)`` about unit ``axis (..., 3)`` by ``angle (...)`` radians."""
    c, s = torch.cos(angle)[..., None], torch.sin(angle)[..., None]
    axis = axis.expand_as(v)
    kv = (axis * v).sum(-1, keepdim=True)
    return v * c + torch.cross(axis, v, dim=-1) * s + axis * kv * (1.0 - c)


def correct_penetration(
    points: torch.Tensor,
    head: TemplateHead | SDFGrid | None = None,
    k: int = PENETRATION_K,
    delta: float = PENETRATION_DELTA,
    clearance: float = CLEARANCE,
    tries: int = 3,
) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Push strands out of the head (paper Appendix C) and flag the hopeless ones.

    Every strand is traversed root to tail. When the look-ahead vertex
    ``p_m`` (``m = i + k``; near the root the pivot is the root itself, so
    every vertex is checked once) is inside the head, the strand is bent
    about the pivot ``p_i`` around ``b = (p_m - p_i) x n`` (``n`` the SDF
    gradient at ``p_m``, i.e. the normal of the nearest surface) by the
    smallest angle ``theta`` that puts ``p_m`` ``clearance`` outside (for a
    locally flat surface). The bend is distributed as in the paper: segment
    ``j >= i`` turns by ``theta * delta^(j - i - k/2)``, normalised so that
    the first ``k`` segments turn by ``theta`` on average (each at most 90
    degrees); rotating segments rather than vertices keeps every segment
    length exactly, and the tail beyond the bend keeps its direction. Up to
    ``tries`` bends per look-ahead vertex (the flat-surface angle is
    approximate). Note that k is the look-ahead in vertices, not an
    iteration count.

    Args:
        points: ``(N, 100, 3)`` strands in metres (not modified).
        head: the template head or its :class:`SDFGrid`.
        k: look-ahead (vertices); delta: decay of the bend along the strand.
        clearance: metres outside the surface for a pushed vertex.

    Returns:
        ``points (N, 100, 3)`` corrected, ``keep (N,)`` bool -- False for the
        strands that still have a vertex (1..99) inside after the traversal
        (the paper removes them) -- and a report ``{"strands", "bent",
        "removed", "bends"}``.
    """
    out = _check(points).detach().clone().float()
    sdf = _sdf(head)
    n, length, _ = out.shape
    # only strands with a vertex inside are ever bent: traverse just those
    candidates = torch.nonzero(inside_vertices(out, sdf).any(1))[:, 0]
    p = out[candidates]
    bent = torch.zeros(len(p), dtype=torch.bool)
    bends = 0
    arange = torch.arange(length - 1, dtype=p.dtype)
    with _one_thread():
        for m in range(1, length if len(p) else 1):
            i = max(0, m - k)
            kappa = m - i
            w = delta ** (arange[: length - 1 - i] - kappa / 2.0)
            w = w / w[:kappa].mean()  # the first kappa segments turn by theta on average
            d = sdf(p[:, m])
            bad = torch.nonzero(d < 0)[:, 0]
            for _ in range(tries):
                if len(bad) == 0:
                    break
                tail = p[bad, i:]  # (S, L - i, 3): the pivot and everything after it
                pivot, target = tail[:, 0], tail[:, kappa]
                normal = sdf.gradient(target)
                normal = normal / normal.norm(dim=-1, keepdim=True).clamp(min=1e-12)
                chord = target - pivot
                clen = chord.norm(dim=-1).clamp(min=1e-9)
                up = (chord * normal).sum(-1)
                need = (up + clearance - d[bad]) / clen
                theta = torch.asin(need.clamp(-1.0, 1.0)) - torch.asin((up / clen).clamp(-1.0, 1.0))
                axis = torch.cross(chord, normal, dim=-1)
                alen = axis.norm(dim=-1, keepdim=True)
                if bool((alen <= 1e-9 * clen[:, None]).any()):
                    # chord straight along -n: any axis perpendicular to the normal will do
                    other = torch.where(normal[:, :1].abs() < 0.9, torch.tensor([1.0, 0.0, 0.0]),
                                        torch.tensor([0.0, 0.0, 1.0]))  # fmt: skip
                    axis = torch.where(alen > 1e-9 * clen[:, None], axis,
                                       torch.cross(normal, other, dim=-1))  # fmt: skip
                    alen = axis.norm(dim=-1, keepdim=True)
                axis = axis / alen
                angle = (theta[:, None] * w[None]).clamp(max=math.pi / 2)  # (S, L-1-i)
                seg = _rotate(tail[:, 1:] - tail[:, :-1], axis[:, None], angle)
                tail = pivot[:, None] + seg.cumsum(dim=1)  # vertices i+1 .. L-1
                p[bad, i + 1 :] = tail
                bent[bad] = True
                bends += len(bad)
                dn = sdf(tail[:, kappa - 1])
                d[bad] = dn
                bad = bad[dn < 0]
    out[candidates] = p
    inside = inside_vertices(p, sdf).any(1)
    keep = torch.ones(n, dtype=torch.bool)
    keep[candidates[inside]] = False
    report = {
        "strands": n,
        "bent": int(bent.sum()),
        "removed": int(inside.sum()),
        "bends": int(bends),
    }
    return out, keep, report


# --------------------------------------------------------------------------- noise


def frequency_noise(
    points: torch.Tensor, scale: float, generator: torch.Generator | int = 0
) -> torch.Tensor:
    """Perturb strands in the frequency domain, roots fixed.

    The 459-value code (:mod:`prior.freq_code`) of each strand gets
    multiplicative amplitude noise ``|F| * max(0, 1 + scale * e)`` -- one
    draw per (strand, axis, band), shared by the 3 segments so that the
    segments stay joined smoothly (a per-axis stretch for the DC band) -- and
    phase noise of ``scale`` radians (std) per segment on bands >= 1 (the DC
    band is real). Bands without energy stay without, so smooth strands stay
    smooth.

    Args:
        points: ``(N, 100, 3)`` metres.
        scale: noise level; 0 returns the input unchanged. ~0.02 subtle,
            0.05 mild, 0.2 messy.
        generator: a ``torch.Generator`` or a seed.

    Returns:
        ``(N, 100, 3)`` with the same roots.
    """
    p = _check(points)
    if scale < 0:
        raise GroomfitError("noise must be >= 0")
    if scale == 0 or len(p) == 0:
        return p
    g = generator if isinstance(generator, torch.Generator) else _generator(generator, 0)
    code = fc.encode((p - p[:, :1]).float())
    return fc.decode(_perturb_code(code, scale, g), p[:, 0].float()).to(p.dtype)


def _perturb_code(code: torch.Tensor, scale: float, g: torch.Generator) -> torch.Tensor:
    """Codes ``(N, 459)`` with the noise of :func:`frequency_noise`."""
    n = len(code)
    parts = code.reshape(n, 3, fc.NUM_SEGMENTS, 3, fc.NUM_BANDS)
    amp, cos, sin = parts.unbind(1)
    e_amp = torch.randn(n, 1, 3, fc.NUM_BANDS, generator=g)
    amp = amp * (1.0 + scale * e_amp).clamp(min=0.0)
    e_phase = torch.randn(n, fc.NUM_SEGMENTS, 3, fc.NUM_BANDS, generator=g)
    e_phase[..., 0] = 0.0
    phase = torch.atan2(sin, cos) + scale * e_phase
    return torch.stack([amp, torch.cos(phase), torch.sin(phase)], dim=1).reshape(n, fc.CODE_SIZE)


# --------------------------------------------------------------------------- wisps


def kmeans(
    x: torch.Tensor, clusters: int, generator: torch.Generator | int = 0, iterations: int = 20
) -> tuple[torch.Tensor, torch.Tensor]:
    """Lloyd's k-means, seeded.

    Args:
        x: ``(N, F)`` features.
        clusters: number of clusters (clamped to N).
        generator: a ``torch.Generator`` or a seed (initial centres: a random
            subset of the points; an emptied cluster takes the point farthest
            from its centre).

    Returns:
        ``labels (N,)`` long and ``centres (clusters, F)``.
    """
    x = x.detach().float()
    n = len(x)
    w = max(1, min(int(clusters), n))
    g = generator if isinstance(generator, torch.Generator) else _generator(generator, 1)
    mean = x.mean(0, keepdim=True)
    x = x - mean  # centred: the |x|^2 - 2 x.c + |c|^2 expansion stays accurate in float32
    x2 = (x * x).sum(1, keepdim=True)
    centres = x[torch.randperm(n, generator=g)[:w]].clone()
    labels = torch.full((n,), -1, dtype=torch.long)
    for _ in range(iterations):
        dist = (x2 - 2.0 * x @ centres.T + (centres * centres).sum(1)[None]).clamp(min=0)
        best, new = dist.min(dim=1)
        if torch.equal(new, labels):
            break
        labels = new
        count = torch.bincount(labels, minlength=w).to(x.dtype)
        sums = torch.zeros_like(centres).index_add_(0, labels, x)
        empty = count == 0
        centres = torch.where(empty[:, None], centres, sums / count.clamp(min=1)[:, None])
        if empty.any():
            far = torch.topk(best, int(empty.sum())).indices
            centres[empty] = x[far]
    centres = centres + mean
    return labels, centres


def form_wisps(
    points: torch.Tensor,
    wisps: int,
    stickiness: float,
    generator: torch.Generator | int = 0,
    features: str = "roots",
    l_bar: float = L_BAR,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Clump strands into wisps (paper Sec. 3.5, Eq. 7).

    Strands are clustered into ``wisps`` clusters by k-means on their root
    positions (``features="roots"``: wisps are patches of the scalp) or on
    their shapes (``"strands"``: every 9th vertex, root-relative). Each
    strand's vertex ``i`` moves towards vertex ``i`` of its cluster's centre
    strand (the mean strand) by the fraction ``delta_i`` of Eq. 7::

        delta_i = min(1, sum_{j <= i} s * min(1, l_j / l_bar) / max(1, d_j^2) * dl_j / l_bar)

    with ``l_j`` the arc length from the root (so ``delta_1 = 0``: roots stay),
    ``d_j`` the distance to the centre strand in centimetres (strands within
    1 cm feel the full stickiness), ``l_bar = 5 cm``. Eq. 7 accumulates
    per vertex; here the increments are per ``l_bar`` of arc length (the
    ``dl_j / l_bar`` factor), so ``s`` means the same for any strand length
    and vertex count: at ``s = 1`` a strand close to its centre reaches it
    1.5 ``l_bar`` from the root, at ``s = 0.1`` after ~10 ``l_bar``.

    Args:
        points: ``(N, 100, 3)`` metres.
        wisps: number of clusters w; 0 skips.
        stickiness: s >= 0; 0 skips.
        generator: a ``torch.Generator`` or a seed (the k-means init).

    Returns:
        ``(N, 100, 3)`` strands and ``labels (N,)`` (None when skipped).
    """
    p = _check(points)
    if wisps < 0 or stickiness < 0:
        raise GroomfitError("wisps and stickiness must be >= 0")
    if wisps == 0 or stickiness == 0 or len(p) == 0:
        return p, None
    if features == "roots":
        feats = p[:, 0]
    elif features == "strands":
        feats = (p[:, ::9] - p[:, :1]).reshape(len(p), -1)
    else:
        raise ValueError("features must be 'roots' or 'strands'")
    labels, _ = kmeans(feats, wisps, generator)
    w = int(labels.max()) + 1
    count = torch.bincount(labels, minlength=w).to(p.dtype)
    centre = torch.zeros(w, NUM_POINTS, 3, dtype=p.dtype).index_add_(0, labels, p)
    centre = centre / count[:, None, None]
    c = centre[labels]  # (N, 100, 3)
    seg = (p[:, 1:] - p[:, :-1]).norm(dim=-1)
    arc = torch.cat([torch.zeros(len(p), 1, dtype=p.dtype), seg.cumsum(1)], 1)  # l_i
    dl = torch.cat([torch.zeros(len(p), 1, dtype=p.dtype), seg], 1)
    d_cm = (p - c).norm(dim=-1) * 100.0
    inc = stickiness * (arc / l_bar).clamp(max=1.0) / d_cm.square().clamp(min=1.0) * dl / l_bar
    frac = inc.cumsum(1).clamp(max=1.0)[..., None]
    return p + frac * (c - p), labels


# --------------------------------------------------------------------------- duplication


def _scalp_interp(head: TemplateHead, resolution, uv: torch.Tensor) -> torch.Tensor:
    """Scalp positions ``(N, 3)`` at UVs ``(N, 2)``: bilinear over the texel
    centres of the ``resolution`` map inside the UV disc (renormalised)."""
    scalp = head.scalp(resolution)
    h, w = scalp.mask.shape
    pos = torch.from_numpy(scalp.positions).double()
    valid = torch.from_numpy(np.linalg.norm(scalp.normals, axis=-1) > 0.5)  # in the UV disc
    fy = uv[:, 1].double() * h - 0.5
    fx = uv[:, 0].double() * w - 0.5
    y0, x0 = fy.floor().long(), fx.floor().long()
    out = torch.zeros(len(uv), 3, dtype=torch.float64)
    total = torch.zeros(len(uv), dtype=torch.float64)
    for dy in (0, 1):
        for dx in (0, 1):
            yy, xx = (y0 + dy).clamp(0, h - 1), (x0 + dx).clamp(0, w - 1)
            wt = (1 - (fy - (y0 + dy)).abs()).clamp(min=0) * (1 - (fx - (x0 + dx)).abs()).clamp(
                min=0
            )
            wt = wt * valid[yy, xx]
            out += wt[:, None] * pos[yy, xx]
            total += wt
    return out / total.clamp(min=1e-12)[:, None]


def duplicate(
    points: torch.Tensor,
    root_uv: torch.Tensor | None,
    copies: int,
    noise: float = 0.02,
    generator: torch.Generator | int = 0,
    head: TemplateHead | None = None,
    resolution: tuple[int, int] = DENSE_RES,
    jitter: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Every strand ``copies`` times: copy 0 as it is, the others varied.

    A varied copy gets :func:`frequency_noise` of ``noise`` and a root moved
    uniformly within ``jitter`` texels of the ``resolution`` map around its
    UV (``jitter = 1``: anywhere in its texel), placed on the scalp at the
    new UV with the original root's height above the scalp kept. Without
    ``root_uv`` the roots are mapped to their nearest dense texel first.

    Args:
        points: ``(N, 100, 3)`` metres; root_uv: ``(N, 2)`` or None.
        copies: >= 1.
        head: the template head (default: the shared one).

    Returns:
        ``(copies * N, 100, 3)`` strands, copy-major (the input first), and
        their ``(copies * N, 2)`` root UVs.
    """
    p = _check(points)
    if copies < 1:
        raise GroomfitError("duplicates must be >= 1")
    if copies == 1 or len(p) == 0:
        return p, root_uv
    head = head or template_head()
    g = generator if isinstance(generator, torch.Generator) else _generator(generator, 2)
    if root_uv is None:
        from scipy.spatial import cKDTree

        scalp = head.scalp(resolution)
        _, idx = cKDTree(scalp.positions[scalp.mask]).query(p[:, 0].detach().cpu().numpy())
        root_uv = torch.from_numpy(scalp.uv[scalp.mask][idx])
    uv = root_uv.detach().cpu().double()
    h, w = resolution
    here = _scalp_interp(head, resolution, uv)
    height = p[:, 0].detach().cpu().double() - here  # root offset from the scalp, kept
    extra = copies - 1
    size = torch.tensor([1.0 / w, 1.0 / h], dtype=torch.float64)
    shift = (torch.rand(extra * len(p), 2, generator=g, dtype=torch.float64) - 0.5) * jitter * size
    new_uv = (uv.repeat(extra, 1) + shift).clamp(0.0, 1.0)
    new_root = _scalp_interp(head, resolution, new_uv) + height.repeat(extra, 1)
    root = new_root.to(p.dtype)
    if noise > 0:  # encode once, perturb every copy's code
        code = fc.encode((p - p[:, :1]).float()).repeat(extra, 1)
        varied = fc.decode(_perturb_code(code, noise, g), root.float()).to(p.dtype)
    else:
        varied = (p - p[:, :1]).repeat(extra, 1, 1) + root[:, None]
    return torch.cat([p, varied]), torch.cat([root_uv, new_uv.to(root_uv.dtype)])


# --------------------------------------------------------------------------- pipeline


@dataclass
class RefineConfig:
    """The refinement of the dense groom: noise, wisps, duplication, penetration.

    The module docstring gives the defaults.

    Attributes:
        noise: frequency noise level (:func:`frequency_noise`); 0 = none.
        wisps: k-means clusters w; 0 = no wisps.
        stickiness: Eq. 7's s; 0 = no wisps.
        duplicates: copies of every strand (1 = no duplication).
        penetration: run the penetration correction (and removal).
        seed: seeds every random step.
        duplicate_noise: frequency noise of the varied copies.
        root_jitter: root jitter of the copies, in dense texels.
        wisp_features: ``"roots"`` or ``"strands"`` (k-means features).
        resolution: the dense map the root UVs refer to.
    """

    # metadata: the command-line help of the settings a user tunes
    noise: float = field(default=0.05, metadata={
        "help": "frequency-domain noise; 0 = regular, 0.2 = messy", "metavar": "X"})  # fmt: skip
    wisps: int = field(default=150, metadata={
        "help": "k-means wisp clusters; 0 = none", "metavar": "W"})  # fmt: skip
    stickiness: float = field(default=0.15, metadata={
        "help": "wisp stickiness s of Eq. 7; 0 = none", "metavar": "S"})  # fmt: skip
    duplicates: int = field(default=6, metadata={
        "help": "copies of every dense strand, varied", "metavar": "K"})  # fmt: skip
    penetration: bool = field(default=True, metadata={
        "help": "the penetration correction (and the removal of strands inside the head)"})  # fmt: skip
    seed: int = 0
    duplicate_noise: float = field(default=0.02, metadata={
        "help": "frequency noise of the varied copies", "metavar": "X"})  # fmt: skip
    root_jitter: float = field(default=1.0, metadata={
        "help": "root jitter of the copies, in dense texels", "metavar": "T"})  # fmt: skip
    wisp_features: str = field(default="roots", metadata={
        "help": "k-means features of the wisps", "choices": ("roots", "strands")})  # fmt: skip
    resolution: tuple[int, int] = field(default=DENSE_RES)

    def validate(self) -> RefineConfig:
        for name in ("noise", "stickiness", "duplicate_noise", "root_jitter"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise GroomfitError(f"{name.replace('_', '-')} must be a number >= 0, not {value}")
        if self.wisps < 0:
            raise GroomfitError(f"wisps must be >= 0, not {self.wisps}")
        if self.duplicates < 1:
            raise GroomfitError(f"duplicates must be >= 1, not {self.duplicates}")
        if self.wisp_features not in ("roots", "strands"):
            raise GroomfitError("wisp features must be 'roots' or 'strands'")
        return self


def refine(
    strands: Strands,
    config: RefineConfig | None = None,
    head: TemplateHead | None = None,
    progress: Callable[[str, float, int], None] | None = None,
) -> tuple[Strands, dict]:
    """Noise, wisps, duplication and penetration correction of dense strands.

    Args:
        strands: dense :class:`Strands` ``(N, 100, 3)`` (``root_uv`` used by
            the duplication's root jitter when present).
        config: the parameters (default :class:`RefineConfig`).
        head: the template head (default: the shared one).
        progress: called after each stage as ``progress(stage, seconds, strands)``.

    Returns:
        The refined :class:`Strands` (widths dropped) and a report:
        ``strands_in``, ``strands``, ``seconds`` per stage, the
        ``penetration_permille_before/after`` (vertices) and
        ``penetration_strand_permille_before/after``, ``removed_penetrating``,
        ``bent``, the ``config``.
    """
    cfg = (config or RefineConfig()).validate()
    head = head or template_head()
    p = _check(strands.points).detach().float().cpu()
    uv = None if strands.root_uv is None else strands.root_uv.detach().float().cpu()
    seconds: dict[str, float] = {}

    def done(stage: str, t0: float) -> None:
        seconds[stage] = time.perf_counter() - t0
        if progress:
            progress(stage, seconds[stage], len(p))

    report: dict = {"strands_in": len(p)}
    before = _permille(inside_vertices(p, head))
    report["penetration_permille_before"] = before["vertex"]
    report["penetration_strand_permille_before"] = before["strand"]
    t = time.perf_counter()
    p = frequency_noise(p, cfg.noise, _generator(cfg.seed, 0))
    done("noise", t)
    t = time.perf_counter()
    p, labels = form_wisps(p, cfg.wisps, cfg.stickiness, _generator(cfg.seed, 1), cfg.wisp_features)
    report["wisps"] = 0 if labels is None else int(labels.max()) + 1
    done("wisps", t)
    t = time.perf_counter()
    p, uv = duplicate(
        p, uv, cfg.duplicates, cfg.duplicate_noise, _generator(cfg.seed, 2), head,
        cfg.resolution, cfg.root_jitter,
    )  # fmt: skip
    done("duplicate", t)
    report["removed_penetrating"] = 0
    report["bent"] = 0
    if cfg.penetration:
        t = time.perf_counter()
        p, keep, pen = correct_penetration(p, head)
        p = p[keep]
        uv = None if uv is None else uv[keep]
        report["removed_penetrating"] = pen["removed"]
        report["bent"] = pen["bent"]
        done("penetration", t)
    report["strands"] = len(p)
    after = _permille(inside_vertices(p, head))
    report["penetration_permille_after"] = after["vertex"]
    report["penetration_strand_permille_after"] = after["strand"]
    report["seconds"] = seconds
    report["config"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    return Strands(p, uv), report
