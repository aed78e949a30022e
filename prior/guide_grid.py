"""Guides on the scalp UV grid and the guide neighbours of every dense texel.

Guides live on the ``T`` scalp texels of the 24 x 32 guide map (row-major
order of the guide scalp mask, as :class:`prior.model.Guides`); dense strands
grow from the ~25,670 scalp texels of the 216 x 288 map. Each dense texel has
four neighbouring guide texels: the corners of the cell of the guide grid
that holds its UV (the 9 x 9 dense texels of a guide texel's block straddle
four cells; the centre texel of a block coincides with its guide).
Neighbours off the guide scalp mask (or off the grid) are excluded and the
bilinear weights renormalised over the on-scalp ones (every dense scalp
texel has at least one).

    gmap = guide_map(strands_from_a_file)       # GuideMap: roots -> guide texels
    nb = neighbours()                           # Neighbours of the 216 x 288 map

How dense strands are made from them: :mod:`prior.densify` (the fixed
baselines) and :mod:`prior.upsampler` (the neural weights).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch
from scipy.spatial import cKDTree

from prior import GroomfitError
from prior.head import DENSE_RES, GUIDE_RES, TemplateHead, template_head
from prior.strands import NUM_POINTS, Strands

ON_SCALP_M = 0.005
"""Guide roots farther than this from the head surface are not on the template scalp."""


@dataclass(frozen=True)
class Neighbours:
    """The four guide neighbours of every dense scalp texel.

    Corner order ``(r0, c0), (r0, c1), (r1, c0), (r1, c1)``: the guide cell
    holding the dense texel's UV, top-left corner first.

    Attributes:
        resolution: dense map ``(H, W)``.
        texels: ``(D, 2)`` long, dense ``(row, col)`` of the D dense scalp
            texels, row-major (the order of :meth:`ScalpMap.roots`).
        index: ``(D, 4)`` long, guide index in ``0..T-1`` (row-major order
            of the guide scalp mask), ``-1`` where the corner is off the
            guide scalp or off the grid.
        weights: ``(D, 4)`` float32 bilinear weights renormalised over the
            on-scalp corners (sum 1; 0 where ``index`` is -1).
        distance: ``(D, 4)`` float32 UV distance from the dense texel to each
            corner's texel centre, in guide texels (the paper's 4 distance
            channels).
        nearest: ``(D,)`` long, the corner (0..3) of the nearest on-scalp
            neighbour (the largest weight).
        roots: ``(D, 3)`` float32 dense root positions on the scalp (metres).
        normals: ``(D, 3)`` float32 outward unit scalp normals.
        uv: ``(D, 2)`` float32 texel-centre UVs.
        guide_normals: ``(T, 3)`` float32 normals of the guide texels.
    """

    resolution: tuple[int, int]
    texels: torch.Tensor
    index: torch.Tensor
    weights: torch.Tensor
    distance: torch.Tensor
    nearest: torch.Tensor
    roots: torch.Tensor
    normals: torch.Tensor
    uv: torch.Tensor
    guide_normals: torch.Tensor

    def __len__(self) -> int:
        return self.texels.shape[0]

    def gather(self, maps: torch.Tensor) -> torch.Tensor:
        """Per-texel values of maps: ``(B, C, H, W)`` -> ``(B, D, C)``."""
        h, w = self.resolution
        if maps.ndim != 4 or tuple(maps.shape[-2:]) != (h, w):
            raise ValueError(f"maps must be (B, C, {h}, {w}), got {tuple(maps.shape)}")
        t = self.texels.to(maps.device)
        return maps[:, :, t[:, 0], t[:, 1]].transpose(1, 2)

    def scatter(self, values: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
        """Maps of per-texel values: ``(B, D, C)`` -> ``(B, C, H, W)`` (``fill`` off the scalp)."""
        if values.ndim != 3 or values.shape[1] != len(self):
            raise ValueError(f"values must be (B, {len(self)}, C), got {tuple(values.shape)}")
        b, _, c = values.shape
        out = values.new_full((b, c, *self.resolution), fill)
        t = self.texels.to(values.device)
        out[:, :, t[:, 0], t[:, 1]] = values.transpose(1, 2)
        return out


@dataclass
class GuideMap:
    """Guides on the guide scalp texels.

    Attributes:
        strands: ``(T, 100, 3)`` float32 metres, one per guide scalp texel in
            row-major order (anything where ``present`` is False).
        present: ``(T,)`` bool, False where bald (or where no guide was given).
    """

    strands: torch.Tensor
    present: torch.Tensor


def _guide_scalp(head: TemplateHead):
    scalp = head.scalp(GUIDE_RES)
    return scalp, np.argwhere(scalp.mask)


@lru_cache(maxsize=4)
def _neighbours_cached(head: TemplateHead, resolution: tuple[int, int]) -> Neighbours:
    gscalp, gtexels = _guide_scalp(head)
    gh, gw = GUIDE_RES
    h, w = resolution
    if h < gh or w < gw:
        raise ValueError(f"dense resolution {resolution} is coarser than the guide map {GUIDE_RES}")
    guide_index = np.full(GUIDE_RES, -1, dtype=np.int64)
    guide_index[tuple(gtexels.T)] = np.arange(len(gtexels))
    dscalp = head.scalp(resolution)
    texels = np.argwhere(dscalp.mask)  # row-major, = ScalpMap.roots() order
    pos, nrm, uv = dscalp.roots()
    gy = uv[:, 1].astype(np.float64) * gh - 0.5  # continuous guide-grid coordinates
    gx = uv[:, 0].astype(np.float64) * gw - 0.5
    y0, x0 = np.floor(gy).astype(np.int64), np.floor(gx).astype(np.int64)
    index = np.empty((len(texels), 4), dtype=np.int64)
    weights = np.empty((len(texels), 4))
    distance = np.empty((len(texels), 4))
    for corner, (dy, dx) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
        yy, xx = y0 + dy, x0 + dx
        inside = (yy >= 0) & (yy < gh) & (xx >= 0) & (xx < gw)
        idx = np.full(len(texels), -1, dtype=np.int64)
        idx[inside] = guide_index[yy[inside], xx[inside]]
        index[:, corner] = idx
        weights[:, corner] = (1.0 - np.abs(gy - yy)) * (1.0 - np.abs(gx - xx)) * (idx >= 0)
        distance[:, corner] = np.hypot(gy - yy, gx - xx)
    total = weights.sum(axis=1, keepdims=True)
    if (total <= 0).any():  # not for the template head; guards another resolution
        raise GroomfitError(f"{int((total <= 0).sum())} dense texels have no guide neighbour")
    weights /= total
    # ties (texels exactly between guides) go to the first corner
    nearest = np.argmax(np.where(index >= 0, weights + 1e-9 * (4 - np.arange(4)), -1.0), axis=1)
    f32 = dict(dtype=torch.float32)
    return Neighbours(
        resolution=tuple(resolution),
        texels=torch.from_numpy(texels),
        index=torch.from_numpy(index),
        weights=torch.as_tensor(weights, **f32),
        distance=torch.as_tensor(distance, **f32),
        nearest=torch.from_numpy(nearest),
        roots=torch.as_tensor(pos, **f32),
        normals=torch.as_tensor(nrm, **f32),
        uv=torch.as_tensor(uv, **f32),
        guide_normals=torch.as_tensor(gscalp.normals[gscalp.mask], **f32),
    )


def neighbours(
    resolution: tuple[int, int] = DENSE_RES, head: TemplateHead | None = None
) -> Neighbours:
    """The guide neighbours of every dense scalp texel (cached per head and resolution)."""
    return _neighbours_cached(head or template_head(), tuple(int(r) for r in resolution))


def assign_texels(
    roots: torch.Tensor | np.ndarray, head: TemplateHead | None = None, what: str = "guides"
) -> tuple[np.ndarray, np.ndarray]:
    """The nearest guide scalp texel of each root.

    Args:
        roots: ``(N, 3)`` root positions in metres, head frame.
        what: names the input in the error message (e.g. the file name).

    Returns:
        ``(N,)`` int64 guide index (0..T-1) and ``(N,)`` distance to that
        texel's root in metres.

    Raises:
        GroomfitError: when a root is more than 5 mm off the head surface or
            farther from its nearest guide texel than that texel's spacing to
            its grid neighbours (i.e. not on the template head's scalp).
    """
    head = head or template_head()
    r = np.asarray(torch.as_tensor(roots).detach().cpu().double().numpy()).reshape(-1, 3)
    if len(r) == 0:
        raise GroomfitError(f"{what}: no strands")
    if not np.isfinite(r).all():
        raise GroomfitError(f"{what}: roots are not finite")
    gscalp, gtexels = _guide_scalp(head)
    gpos = gscalp.positions[gscalp.mask].astype(np.float64)
    dist, idx = cKDTree(gpos).query(r)
    spacing = _texel_spacing(gscalp, gtexels)
    surface = np.abs(head.sdf(torch.from_numpy(r).float()).numpy())
    off = (surface > ON_SCALP_M) | (dist > spacing[idx])
    if off.any():
        worst = max(float(surface[off].max()), float((dist - spacing[idx])[off].max()))
        raise GroomfitError(
            f"{what}: {int(off.sum())} of {len(r)} roots are not on the template head's scalp "
            f"(up to {worst * 1000:.0f} mm off); densify needs guides grown on the template head"
        )
    return idx.astype(np.int64), dist


def _texel_spacing(scalp, texels: np.ndarray) -> np.ndarray:
    """``(T,)`` largest distance (m) from each guide texel root to its on-scalp grid neighbours."""
    pos = scalp.positions.astype(np.float64)
    h, w = scalp.mask.shape
    out = np.zeros(len(texels))
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)):
        yy, xx = texels[:, 0] + dy, texels[:, 1] + dx
        ok = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
        ok[ok] = scalp.mask[yy[ok], xx[ok]]
        d = np.zeros(len(texels))
        d[ok] = np.linalg.norm(pos[yy[ok], xx[ok]] - pos[texels[ok, 0], texels[ok, 1]], axis=1)
        if abs(dy) + abs(dx) == 2:
            d /= np.sqrt(2.0)
        out = np.maximum(out, d)
    return out


def guide_map(
    guides,
    present: torch.Tensor | None = None,
    texels: torch.Tensor | np.ndarray | None = None,
    head: TemplateHead | None = None,
    what: str = "guides",
) -> GuideMap:
    """Put guides on the guide scalp texels.

    Args:
        guides: one of
            * ``(T, 100, 3)`` tensor, one strand per guide scalp texel (the
              order of :class:`prior.model.Guides`), with ``present (T,)``;
            * ``(N, 100, 3)`` tensor or :class:`Strands` with ``texels``:
              ``(N,)`` guide indices (0..T-1) or ``(N, 2)`` guide-map
              ``(row, col)``; ``present (N,)`` optional;
            * :class:`Strands` (or an ``(N, 100, 3)`` tensor with N != T)
              without ``texels``: each strand goes to the guide texel nearest
              its root (:func:`assign_texels`); where several land on one
              texel the closest wins;
            * a :class:`prior.model.Guides` of one groom.
        head: the template head (default: the shared one).
        what: names the input in error messages.

    Returns:
        The :class:`GuideMap`; texels without a guide are not present.
    """
    head = head or template_head()
    gscalp, gtexels = _guide_scalp(head)
    t = len(gtexels)
    if hasattr(guides, "present") and hasattr(guides, "latents"):  # prior.model.Guides
        if guides.strands.shape[0] != 1:
            raise ValueError("guide_map takes the Guides of one groom; index them first")
        guides, present = guides.strands[0], guides.present[0] if present is None else present
    pts = guides.points if isinstance(guides, Strands) else torch.as_tensor(guides)
    if pts.ndim != 3 or pts.shape[1:] != (NUM_POINTS, 3):
        raise ValueError(f"guides must be (N, {NUM_POINTS}, 3), got {tuple(pts.shape)}")
    pts = pts.detach().float().cpu()
    n = pts.shape[0]
    if present is not None:
        present = torch.as_tensor(present).bool().cpu().reshape(-1)
        if len(present) != n:
            raise ValueError(f"present must be ({n},), got {tuple(present.shape)}")
    if texels is None and n == t and not isinstance(guides, Strands):
        return GuideMap(pts, torch.ones(t, dtype=torch.bool) if present is None else present)
    if texels is None:
        idx, dist = assign_texels(pts[:, 0], head, what)
    else:
        tx = np.asarray(torch.as_tensor(texels).cpu().numpy())
        if tx.ndim == 2 and tx.shape == (n, 2):
            lookup = np.full(GUIDE_RES, -1, dtype=np.int64)
            lookup[tuple(gtexels.T)] = np.arange(t)
            idx = lookup[tx[:, 0], tx[:, 1]]
        elif tx.shape == (n,):
            idx = tx.astype(np.int64)
        else:
            raise ValueError(f"texels must be ({n},) or ({n}, 2), got {tx.shape}")
        if ((idx < 0) | (idx >= t)).any():
            raise GroomfitError(f"{what}: texels outside the guide scalp")
        dist = np.zeros(n)
    keep = np.ones(n, dtype=bool) if present is None else present.numpy()
    # closest strand per texel: sort by distance, first occurrence of each texel wins
    order = np.lexsort((dist, idx))
    order = order[keep[order]]
    _, first = np.unique(idx[order], return_index=True)
    chosen = order[first]
    strands = torch.zeros(t, NUM_POINTS, 3)
    strands[torch.from_numpy(idx[chosen])] = pts[torch.from_numpy(chosen)]
    mask = torch.zeros(t, dtype=torch.bool)
    mask[torch.from_numpy(idx[chosen])] = True
    return GuideMap(strands, mask)
