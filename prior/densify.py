"""Upsampling guide strands to dense strands (paper Sec. 3.4: the baselines).

Guides live on the ``T`` scalp texels of the 24 x 32 guide map; dense strands
grow from the ~25,670 scalp texels of the 216 x 288 map, each from its four
neighbouring guides (:mod:`prior.guide_grid`: :func:`guide_map`,
:func:`neighbours`).

    guides = prior.decode(h)                                   # (1, T, 100, 3)
    dense = upsample(guides.strands[0], guides.present[0])     # Strands, ~25K
    dense = upsample(strands_from_a_file)                      # roots -> texels

Methods
    ``nearest``: the nearest on-scalp neighbour's strand (the paper's NN);
    ``bilinear``: the bilinear blend of the present neighbours, weights
    renormalised over them (the paper's BL). Both are :func:`combine` with a
    fixed 5-channel weight map -- one-hot on a neighbour, or all on the
    bilinear channel -- which is exactly what the neural upsampler will
    predict per texel (``Y = sum_i a_i X_i + a_5 B(X)``), so it plugs in
    behind the same :func:`combine` call. :func:`neighbours` exposes the
    neighbour indices, bilinear weights and distances it needs as input.

Working space (the choice documented here)
    A guide is interpolated as its root-relative displacement ``X = strand -
    root`` (``(100, 3)``, metres) *transported* to the dense root: rotated by
    the minimal rotation that takes the guide texel's scalp normal to the
    dense texel's normal (``frame="scalp"``, the default), then blended and
    added to the dense root. On a sphere that rotation is the rigid motion
    that slides the guide over the surface to the new root, so a strand keeps
    its take-off angle and its clearance near the root when it is copied a
    guide texel (1-3 cm) away; for blends of neighbours the rotations cancel
    to first order. It needs no tangent frame (no twist, no dependence on
    the UV parameterisation). ``frame="global"`` blends plain root-relative
    displacements. ``benchmarks/DENSIFY.md`` measures both: the scalp frame
    penetrates less on average (much less for nearest copies in gathered
    styles, less for bilinear across partings) but a little more where
    strands lie along the scalp far from their root (slicked back).

Clearance (``keep_clearance=True``, the default)
    A head is not a sphere, so a strand that hugs the scalp for 20 cm (a bun,
    a ponytail's pulled-back hair) cuts into it when copied a guide texel
    away, however the copy is turned. Each transported neighbour is therefore
    lifted, point by point along the SDF gradient, to at least its guide's
    own height above the scalp at that point, capped at ``CLEARANCE_CAP``
    (5 mm): what hugs the scalp keeps hugging it at the same height, and
    what is farther away than the cap is left alone. The root never moves.
    This is part of transporting a neighbour, before any blend, so the
    nearest copy of a guide that is outside the head is outside too; blends
    can still cut in where neighbours disagree (the chord between two
    strands curving over the head), which is what the neural weights and,
    after them, the App. C correction handle. ``benchmarks/DENSIFY.md``
    measures both settings.

Detail (``detail_sigma``, :data:`DETAIL_SIGMA` in the product path)
    Neighbouring guides rarely share the phase of their curls and waves, so
    a blend of them cancels the detail: four curly guides average to a
    smooth strand (a held-out short_curly groom's own guides densified
    bilinearly score F1 0.878 at 3 mm / 30 deg, 0.935 with the detail kept:
    ``benchmarks/DENSIFY_DETAIL.md``). With
    ``detail_sigma > 0`` each guide is split into its smooth shape (a
    Gaussian along the arc length, ``sigma`` metres, :func:`strand_detail`)
    and its detail (the rest); the dense strand blends the smooth shapes as
    before and takes the detail of its strongest neighbour whole. Where
    neighbours agree the two are the same, where the weights are one-hot
    (``nearest``) nothing changes. :func:`upsample` and :func:`combine`
    default to 0 (the paper's baselines as defined);
    :func:`prior.protocol.densify_guides` and the reconstruction use
    :data:`DETAIL_SIGMA`. The detail is transported with the rotation of
    its guide (not lifted: the penetration correction of :mod:`prior.refine`
    follows).

Missing and bald guides
    Neighbours off the guide scalp mask (or off the grid) are excluded and the
    bilinear weights renormalised over the on-scalp ones (:mod:`prior.guide_grid`).
    A dense texel is bald -- no strand -- when the
    renormalised bilinear weight of its bald neighbours exceeds
    ``bald_threshold`` (0.5: the bilinear upsampling of the baldness map, so
    a bald region keeps its size; a texel whose neighbours are all bald is
    always bald) or, for ``nearest``, when its nearest neighbour is bald.
    Strands are blended from the present neighbours only (weights
    renormalised over them).

Dense roots sit ``ROOT_OFFSET`` (0.2 mm, as the synthetic generator's) above
the scalp along its normal, so that the 4 mm SDF grid does not count them
inside the head. Blends are not resampled: points stay ~uniform in arc
length where neighbours are alike and bunch where they disagree.
"""

from __future__ import annotations

import torch

from prior import GroomfitError
from prior.guide_grid import GuideMap, Neighbours, guide_map, neighbours
from prior.head import DENSE_RES, TemplateHead, template_head
from prior.strands import NUM_POINTS, Strands
from prior.upsampler import shipped_upsampler

METHODS = ("nearest", "bilinear", "neural")
BASELINES = ("nearest", "bilinear")
"""The fixed-weight methods; ``neural`` predicts its weights (:mod:`prior.upsampler`)."""
DEFAULT_METHOD = "neural"
"""What ``groomfit densify`` / ``sample --densify`` and :func:`prior.protocol.densify_guides`
upsample with unless told (``groomfit reconstruct``: ``recon.fit.FitConfig.upsample``;
:func:`upsample` itself defaults to bilinear, the reference its callers name)."""
FRAMES = ("scalp", "global")
ROOT_OFFSET = 2e-4
"""Dense roots sit this far (m) above the scalp (= ``prior.synth.engine.ROOT_OFFSET``)."""

CLEARANCE_CAP = 0.005
"""A transported neighbour point is lifted to at least ``min(guide's clearance, this)`` (m)."""

LIFT_STEPS = 3
"""Gradient steps of the clearance lift (each closes most of what is left)."""

DETAIL_SIGMA = 0.01
"""Arc-length sigma (m) below which a guide's shape is detail that blends do not
average (module docstring): a 1 cm Gaussian keeps the flow of a strand (tens of cm)
and removes curls and waves of a few cm."""


def minimal_rotations(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotations taking unit vectors ``a (..., 3)`` to ``b (..., 3)``
    about ``a x b`` (Rodrigues; a and b are never opposite on one scalp)."""
    v = torch.cross(a, b, dim=-1)
    c = (a * b).sum(-1).clamp(min=-1.0 + 1e-6)
    zero = torch.zeros_like(c)
    vx = torch.stack(
        [zero, -v[..., 2], v[..., 1], v[..., 2], zero, -v[..., 0], -v[..., 1], v[..., 0], zero],
        dim=-1,
    ).reshape(*v.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=a.dtype, device=a.device)
    return eye + vx + vx @ vx / (1.0 + c)[..., None, None]


def strand_detail(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """The detail of root-relative strands: ``x`` minus its Gaussian smoothing
    along the arc length.

    Args:
        x: ``(T, L, 3)`` strands relative to their roots (``x[:, 0] = 0``), metres.
        sigma: the Gaussian's sigma along the strand, metres (> 0); each strand
            converts it to points by its own mean segment length, capped at a
            third of its points.

    Returns:
        ``(T, L, 3)`` detail, zero at the root: the smoothing extends a strand
        by its point reflections through the root and through the tip, so
        that the smooth curve keeps both and a straight strand has no detail.
    """
    if x.ndim != 3 or x.shape[-1] != 3 or x.shape[1] < 2:
        raise ValueError(f"x must be (T, L >= 2, 3), got {tuple(x.shape)}")
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    length = x.shape[1]
    seg = (x[:, 1:] - x[:, :-1]).norm(dim=-1).mean(1).clamp(min=1e-9)  # (T,)
    # in points; at most a third of the strand, so that +-3 sigma of every point
    # stays inside the reflected extension (a strand shorter than 3 sigma keeps
    # the detail below a third of its length)
    s = (sigma / seg).clamp(min=1e-3, max=(length - 1) / 3)[:, None, None]
    tip = x[:, -1:]
    ext = torch.cat([-x.flip(1)[:, :-1], x, 2 * tip - x.flip(1)[:, 1:]], 1)  # (T, 3L - 2, 3)
    i = torch.arange(length, dtype=x.dtype, device=x.device)
    j = torch.arange(-(length - 1), 2 * length - 1, dtype=x.dtype, device=x.device)
    w = torch.exp(-0.5 * ((i[:, None] - j[None]) / s).square())  # (T, L, 3L - 2)
    low = torch.einsum("tlj,tjc->tlc", w / w.sum(-1, keepdim=True), ext)
    return (x - low) * (i > 0)[None, :, None]  # the root's detail is 0 up to rounding


def _bald_texels(present: torch.Tensor, nb: Neighbours, method: str, threshold: float):
    """``(D,)`` bool: dense texels without a strand."""
    idx = nb.index.clamp(min=0)
    on = nb.index >= 0
    here = present[idx] & on  # (D, 4)
    if method == "nearest":
        return ~here.gather(1, nb.nearest[:, None])[:, 0]
    bald_weight = (nb.weights * (on & ~here)).sum(1)
    return (bald_weight > threshold) | ~here.any(1)


def guide_clearance(gmap: GuideMap, head: TemplateHead, cap: float = CLEARANCE_CAP) -> torch.Tensor:
    """``(T, 100)`` each guide point's height above the scalp (head SDF, metres),
    capped at ``cap``: the floor of its transported copies (module docstring)."""
    return head.sdf(gmap.strands).clamp(max=cap)


def transported_neighbours(
    gmap: GuideMap,
    nb: Neighbours,
    sel: torch.Tensor,
    frame: str = "scalp",
    floor: torch.Tensor | None = None,
    head: TemplateHead | None = None,
) -> torch.Tensor:
    """The four neighbour guides of the dense texels ``sel`` moved to their roots.

    Args:
        gmap: the guides on the guide texels.
        nb: :func:`neighbours` of the dense map.
        sel: ``(n,)`` long dense texel indices.
        frame: ``"scalp"`` (turned by the minimal rotation of the guide's
            normal onto the dense texel's) or ``"global"``.
        floor: ``(T, 100)`` :func:`guide_clearance` to keep (None: no lift).
        head: whose SDF lifts the copies (default: the shared one).

    Returns:
        ``(n, 4, 100, 3)`` metres, each copy relative to the dense root
        (``nb.roots + ROOT_OFFSET * nb.normals``); corners off the guide
        scalp hold guide 0's copy (their blend weight is 0); those and bald
        guides are not lifted.
    """
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {', '.join(FRAMES)}, not {frame!r}")
    idx = nb.index[sel].clamp(min=0)
    x = gmap.strands[idx]
    x = x - x[:, :, :1]  # (n, 4, 100, 3) root-relative
    if frame == "scalp":
        rot = minimal_rotations(nb.guide_normals[idx], nb.normals[sel][:, None])
        x = torch.einsum("ckij,ckpj->ckpi", rot, x)
    if floor is None:
        return x
    sdf = (head or template_head()).sdf
    base = (nb.roots[sel] + ROOT_OFFSET * nb.normals[sel])[:, None, None]
    want = floor[idx]
    used = (nb.index[sel] >= 0) & gmap.present[idx]  # the others have no blend weight
    low = (want > sdf(x + base)) & used[..., None]
    low[:, :, 0] = False  # the root stays on its texel
    where = torch.nonzero(low, as_tuple=True)
    if len(where[0]) == 0:
        return x
    p, b, w = x[where], base[where[0], 0, 0], want[where]
    # steps along the normalised SDF gradient; the grid field is not an exact
    # distance, so a few steps (on the points still short) reach the floor
    for _ in range(LIFT_STEPS):
        short = (w - sdf(p + b)).clamp(min=0.0)
        if not bool((short > 0).any()):
            break
        g = sdf.gradient(p + b)
        p = p + short[:, None] * g / g.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    x = x.clone()
    x[where] = p
    return x


def _blend(
    weights5: torch.Tensor,
    gmap: GuideMap,
    nb: Neighbours,
    keep: torch.Tensor,
    frame: str,
    keep_clearance: bool = True,
    head: TemplateHead | None = None,
    detail_sigma: float = 0.0,
) -> torch.Tensor:
    """Dense strands ``(K, 100, 3)`` at the kept texels from per-texel weights ``(D, 5)``;
    with ``detail_sigma`` > 0 the detail of the strongest neighbour replaces the
    blend's (module docstring)."""
    if frame not in FRAMES:  # checked here too: a groom without strands never transports
        raise ValueError(f"frame must be one of {', '.join(FRAMES)}, not {frame!r}")
    head = head or template_head()
    sel = torch.nonzero(keep)[:, 0]
    idx = nb.index[sel].clamp(min=0)
    here = gmap.present[idx] & (nb.index[sel] >= 0)  # (K, 4)
    a = weights5[sel].float()
    bil = nb.weights[sel] * here
    bil = bil / bil.sum(1, keepdim=True).clamp(min=1e-12)
    # a missing neighbour's weight moves onto the bilinear channel (weights keep their sum)
    a5 = a[:, 4] + (a[:, :4] * ~here).sum(1)
    eff = a[:, :4] * here + a5[:, None] * bil  # (K, 4)
    floor = guide_clearance(gmap, head) if keep_clearance else None
    base = nb.roots[sel] + ROOT_OFFSET * nb.normals[sel]
    out = torch.empty(len(sel), NUM_POINTS, 3)
    detail = None
    if detail_sigma > 0 and len(gmap.strands):
        g = gmap.strands.double()
        detail = strand_detail(g - g[:, :1], detail_sigma).float()  # (T, 100, 3)
        strongest = eff.argmax(1)
    for s in range(0, len(sel), 4096):
        part = slice(s, s + 4096)
        x = transported_neighbours(gmap, nb, sel[part], frame, floor, head)
        out[part] = torch.einsum("ck,ckpi->cpi", eff[part], x) + base[part, None]
        if detail is not None:
            d = detail[idx[part]]  # (c, 4, 100, 3)
            if frame == "scalp":
                rot = minimal_rotations(nb.guide_normals[idx[part]], nb.normals[sel[part]][:, None])
                d = torch.einsum("ckij,ckpj->ckpi", rot, d)
            own = d[torch.arange(len(d)), strongest[part]]
            out[part] += own - torch.einsum("ck,ckpi->cpi", eff[part], d)
    return out


def _check_method(method: str, allowed: tuple[str, ...] = METHODS) -> None:
    if method not in allowed:
        raise GroomfitError(f"method must be one of {', '.join(allowed)}, not {method!r}")


def method_weights(
    method: str, resolution: tuple[int, int] = DENSE_RES, head: TemplateHead | None = None
) -> torch.Tensor:
    """The fixed ``(5, H, W)`` weight map of a baseline method: one-hot on the
    nearest neighbour (``nearest``) or all on the bilinear channel (``bilinear``)."""
    _check_method(method, BASELINES)
    nb = neighbours(resolution, head)
    w = torch.zeros(len(nb), 5)
    if method == "nearest":
        w[torch.arange(len(nb)), nb.nearest] = 1.0
    else:
        w[:, 4] = 1.0
    return nb.scatter(w[None])[0]


def combine(
    weights: torch.Tensor,
    guides,
    present: torch.Tensor | None = None,
    *,
    texels=None,
    resolution: tuple[int, int] | None = None,
    frame: str = "scalp",
    keep_clearance: bool = True,
    bald: str = "bilinear",
    bald_threshold: float = 0.5,
    head: TemplateHead | None = None,
    detail_sigma: float = 0.0,
) -> Strands | list[Strands]:
    """Dense strands from a 5-channel weight map (the neural upsampler's output).

    Per dense texel ``Y = a_1 X_1 + ... + a_4 X_4 + a_5 B(X)`` with ``X_i`` the
    four neighbour guides transported to the dense root (see the module
    docstring) and ``B`` their bilinear blend over the present ones. The
    weight of a missing or bald neighbour moves onto ``a_5``.

    Args:
        weights: ``(5, H, W)`` or ``(B, 5, H, W)`` weight maps (channel 4 = bilinear).
        guides: as :func:`guide_map`; with a batch, ``(B, T, 100, 3)``.
        present: ``(T,)`` / ``(B, T)`` bool, False where bald.
        texels: see :func:`guide_map` (unbatched only).
        resolution: the dense map; default the weight map's ``(H, W)``.
        frame: ``"scalp"`` (transported) or ``"global"`` displacements.
        keep_clearance: lift each transported neighbour to its guide's
            height above the scalp (module docstring).
        bald: which rule makes a dense texel bald: ``"bilinear"`` (bald weight
            > ``bald_threshold``) or ``"nearest"`` (nearest neighbour bald).
        head: the template head (default: the shared one).
        detail_sigma: > 0: blend the guides' smooth shapes and copy the
            strongest neighbour's detail (metres; module docstring).

    Returns:
        :class:`Strands` ``(K, 100, 3)`` with ``root_uv``, one per non-bald
        dense texel (row-major); a list of them for batched input.
    """
    if weights.ndim == 4:
        g = torch.as_tensor(guides)
        if g.ndim != 4 or g.shape[0] != weights.shape[0]:
            raise ValueError("batched weights need guides (B, T, 100, 3)")
        return [
            combine(
                weights[b],
                g[b],
                None if present is None else present[b],
                resolution=resolution,
                frame=frame,
                keep_clearance=keep_clearance,
                bald=bald,
                bald_threshold=bald_threshold,
                head=head,
                detail_sigma=detail_sigma,
            )  # fmt: skip
            for b in range(weights.shape[0])
        ]
    if weights.ndim != 3 or weights.shape[0] != 5:
        raise ValueError(f"weights must be (5, H, W) or (B, 5, H, W), got {tuple(weights.shape)}")
    _check_method(bald, BASELINES)
    head = head or template_head()
    nb = neighbours(resolution or tuple(weights.shape[-2:]), head)
    gmap = guide_map(guides, present, texels, head)
    w5 = nb.gather(weights.detach().float().cpu()[None])[0]  # (D, 5)
    keep = ~_bald_texels(gmap.present, nb, bald, bald_threshold)
    pts = _blend(w5, gmap, nb, keep, frame, keep_clearance, head, detail_sigma)
    return Strands(pts, nb.uv[keep])


def upsample(
    guides,
    present: torch.Tensor | None = None,
    *,
    texels=None,
    method: str = "bilinear",
    resolution: tuple[int, int] = DENSE_RES,
    frame: str = "scalp",
    keep_clearance: bool = True,
    bald_threshold: float = 0.5,
    head: TemplateHead | None = None,
    upsampler=None,
    detail_sigma: float = 0.0,
) -> Strands:
    """Dense strands from guides.

    Args:
        guides: ``(T, 100, 3)`` on the guide texels, :class:`Strands` or
            anything else :func:`guide_map` takes.
        present: ``(T,)`` bool (False = bald) for texel-ordered guides.
        texels: the guide texel of each strand (see :func:`guide_map`).
        method: ``"nearest"``, ``"bilinear"`` or ``"neural"`` (the weight map
            of :class:`prior.upsampler.Upsampler`; 216 x 288 only).
        resolution: the dense map (216 x 288).
        frame: ``"scalp"`` or ``"global"`` (module docstring).
        keep_clearance: lift each transported neighbour to its guide's
            height above the scalp, up to ``CLEARANCE_CAP`` (module docstring).
        bald_threshold: bilinear bald weight above which a texel is bald.
        head: the template head (default: the shared one).
        upsampler: the :class:`prior.upsampler.Upsampler` of ``neural``
            (default: the shipped weights).
        detail_sigma: > 0: blend the guides' smooth shapes and copy the
            strongest neighbour's detail (metres; module docstring,
            :data:`DETAIL_SIGMA`); 0: blend whole strands.

    Returns:
        :class:`Strands` ``(K, 100, 3)`` metres with ``root_uv``, one per
        non-bald dense scalp texel in row-major order.
    """
    _check_method(method)
    head = head or template_head()
    nb = neighbours(resolution, head)
    gmap = guide_map(guides, present, texels, head)
    if method == "neural":
        if tuple(resolution) != DENSE_RES:
            raise GroomfitError(f"the neural upsampler makes {DENSE_RES} maps, not {resolution}")
        up = upsampler if upsampler is not None else shipped_upsampler()
        w5 = nb.gather(up.weight_map(gmap.strands, gmap.present, head=head)[None])[0]
    else:
        w5 = torch.zeros(len(nb), 5)
        if method == "nearest":
            w5[torch.arange(len(nb)), nb.nearest] = 1.0
        else:
            w5[:, 4] = 1.0
    bald = "nearest" if method == "nearest" else "bilinear"
    keep = ~_bald_texels(gmap.present, nb, bald, bald_threshold)
    pts = _blend(w5, gmap, nb, keep, frame, keep_clearance, head, detail_sigma)
    return Strands(pts, nb.uv[keep])
