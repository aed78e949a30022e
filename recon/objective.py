"""The objective of the fit: image and scene losses of a set of strands.

Per view ``v`` (:mod:`recon.losses`): orientation of the front layer of
strands against the measured orientation field, outside-the-mask distance of
every point the head does not hide, coverage of the mask; combined over views
by :func:`recon.losses.robust_view_mean`; plus the head penetration penalty
and, with the capture's multi-view geometry (:mod:`recon.geometry.field`),
the 3D terms: every point of the line field explained by its nearest strand,
every strand point inside the hair volume: depth evidence the 2D terms lack.
The prior's own terms are added by the stages (:mod:`recon.stages`).
"""

from __future__ import annotations

import numpy as np
import torch

from prior import GroomfitError
from prior.densify import ROOT_OFFSET, minimal_rotations
from prior.guide_grid import neighbours
from recon.config import ObjectiveConfig
from recon.losses import (
    coverage_loss,
    local_orientation,
    local_orientation_loss,
    orientation_loss,
    outside_loss,
    penetration_loss,
    robust_view_mean,
)
from recon.project import (
    ViewMaps,
    nearest_points,
    project,
    sample_maps,
    visibility,
)

__all__ = ["BilinearGuides", "Objective", "candidate_score", "drift", "spread_views"]


class BilinearGuides:
    """Differentiable bilinear interpolation of guides onto a finer scalp map.

    The image terms see the groom as the densification will make it: a
    sparse set of 320 guides leaves gaps that the coverage term would
    otherwise close by spreading the guides apart. This is the bilinear
    upsampling of :func:`prior.densify.upsample` (scalp frame: neighbour
    displacements rotated to the dense texel's normal), precomputed for one
    baldness pattern so that it is a fixed linear map of the guide points.
    It leaves out densify's clearance lift (nonlinear; the fit's penetration
    term keeps the guides out of the head instead).

    Args:
        present: ``(T,)`` bool guides with hair.
        resolution: the finer map (default 48 x 64: ~4 strands per guide).
        head: the template head.
    """

    def __init__(self, present: torch.Tensor, resolution=(48, 64), head=None) -> None:
        nb = neighbours(tuple(resolution), head)
        dev = present.device
        on = nb.index >= 0
        idx = nb.index.clamp(min=0)
        here = present.cpu()[idx] & on
        bald = (nb.weights * (on & ~here)).sum(1) > 0.5
        keep = ~bald & here.any(1)
        w = nb.weights[keep] * here[keep]
        self.weights = (w / w.sum(1, keepdim=True).clamp(min=1e-12)).to(dev)
        self.index = idx[keep].to(dev)
        self.rot = minimal_rotations(nb.guide_normals[idx[keep]], nb.normals[keep][:, None]).to(dev)
        self.base = (nb.roots[keep] + ROOT_OFFSET * nb.normals[keep]).to(dev)

    def __len__(self) -> int:
        return len(self.base)

    def __call__(self, strands: torch.Tensor, points: torch.Tensor | None = None) -> torch.Tensor:
        """Guides ``(T, 100, 3)`` -> interpolated strands ``(K, P, 3)`` at the
        point indices ``points (P,)`` (default all 100)."""
        disp = strands - strands[:, :1]
        if points is not None:
            disp = disp[:, points]
        x = torch.einsum("kcij,kcpj->kcpi", self.rot.to(disp.dtype), disp[self.index])
        out = torch.einsum("kc,kcpi->kpi", self.weights.to(disp.dtype), x)
        return out + self.base.to(disp.dtype)[:, None]


class Objective:
    """The image + scene loss of a set of guide strands.

    Args:
        views: the per-view targets (fitting frame).
        scale: ``(3,)`` per-axis head scale: points of the template frame are
            multiplied by it before projection (see :class:`recon.align.HeadAlignment`).
        sdf: the template head's :class:`prior.sdf.SDFGrid`.
        cfg: weights and sampling.
        geometry: the capture's :class:`recon.geometry.field.GeometryTerms`
            (fitting frame), or None for the 2D terms alone.
        view_trust: ``(V,)`` in [0, 1], how far each view's mask agrees with
            the others (:func:`recon.stages.objective`): a view's loss may
            discount it only as far as the others contradict it
            (:func:`recon.losses.robust_view_mean`); None: by its loss alone.
    """

    def __init__(
        self, views: list[ViewMaps], scale: torch.Tensor, sdf, cfg: ObjectiveConfig,
        geometry=None, view_trust: torch.Tensor | None = None,
    ) -> None:  # fmt: skip
        self.views, self.scale, self.sdf, self.cfg = views, scale, sdf, cfg
        self.geometry = geometry
        if view_trust is not None:
            view_trust = torch.as_tensor(view_trust, dtype=torch.float32)
            if view_trust.shape != (len(views),):
                raise GroomfitError(f"{len(views)} views but {tuple(view_trust.shape)} view trusts")
        self.view_trust = view_trust
        self._interp: tuple[bytes, BilinearGuides] | None = None
        self.index = torch.arange(0, 100, cfg.point_stride)
        if self.index[-1] != 99:
            self.index = torch.cat([self.index, torch.tensor([99])])

    def with_views(self, index) -> Objective:
        """The same objective on the views ``index`` (a sequence of ints) alone."""
        index = list(index)
        trust = None if self.view_trust is None else self.view_trust[index]
        return Objective([self.views[i] for i in index], self.scale, self.sdf, self.cfg,
                         self.geometry, trust)  # fmt: skip

    def view_terms(self, pts: torch.Tensor, view: ViewMaps) -> dict[str, torch.Tensor]:
        """Loss terms of one view for ``pts (n, l, 3)`` in the fitting frame."""
        n, k, _ = pts.shape
        h, w = view.size
        px = 512.0 / max(h, w)
        uv, z = project(pts.reshape(-1, 3), view.camera)
        unocc, front = visibility(uv, z, view.head_depth)
        out_d = sample_maps(view.outside[None], uv[unocc])[:, 0] * px
        seen_uv = uv[unocc]
        near = nearest_points(seen_uv, view.mask_pixels, h, w, view.mask_index)
        terms = {
            "outside": outside_loss(out_d),
            "coverage": coverage_loss(seen_uv * px, view.mask_pixels * px, nearest=near),
        }
        uv2, f2 = uv.reshape(n, k, 2), front.reshape(n, k)
        seen = f2[:, 1:] & f2[:, :-1]
        a, b = uv2[:, :-1][seen], uv2[:, 1:][seen]
        if len(a) and self.cfg.orientation_sigma > 0:
            # the front segments' dominant orientation around each mask pixel, over
            # at least their spacing: each segment stands for the hair around it
            sigma = (self.cfg.orientation_sigma**2 + view.mask_area / len(a)) ** 0.5
            local = local_orientation(b - a, 0.5 * (a + b), view.mask_pixels, (h, w), sigma)
            s, wsum = local_orientation_loss(local, view.pixel_field)
            terms["orientation"] = s / (wsum + 1e-6)
        elif len(a):
            # per mask pixel, the nearest front segment: normalised by the pixels'
            # confidence (fixed), so hiding or dropping segments cannot lower it
            near = nearest_points(0.5 * (a + b), view.mask_pixels, h, w, view.mask_index)
            s, wsum = orientation_loss((b - a)[near], view.pixel_field)
            terms["orientation"] = s / (wsum + 1e-6)
        else:
            terms["orientation"] = 0.5 + 0.0 * uv.sum()
        return terms

    def __call__(self, strands: torch.Tensor, present: torch.Tensor, interpolate: bool = True):
        """``strands (T, 100, 3)`` template frame, ``present (T,)`` bool ->
        ``(total, terms)``: the scalar loss and a dict of floats (per-term means
        over views, ``view_losses``, ``view_weights``). ``interpolate=False``
        scores the strands alone (dense strands, which need no upsampling)."""
        cfg = self.cfg
        pts = strands[present][:, self.index]
        if len(pts) == 0:
            raise GroomfitError("no guide strand left to fit (everything bald)")
        seen = pts
        if cfg.interpolate and interpolate:
            key = present.cpu().numpy().tobytes()
            if self._interp is None or self._interp[0] != key:
                res = (24 * cfg.interpolate, 32 * cfg.interpolate)
                self._interp = (key, BilinearGuides(present, res))
            seen = torch.cat([pts, self._interp[1](strands, self.index.to(strands.device))])
        fit_pts = seen * self.scale
        per_view, sums = [], {"orientation": 0.0, "outside": 0.0, "coverage": 0.0}
        for view in self.views:
            t = self.view_terms(fit_pts, view)
            per_view.append(
                cfg.orientation_weight * t["orientation"]
                + cfg.outside_weight * t["outside"]
                + cfg.coverage_weight * t["coverage"]
            )
            for k in sums:
                sums[k] += float(t[k].detach()) / len(self.views)
        losses = torch.stack(per_view)
        image, weights = robust_view_mean(losses, trust=self.view_trust)
        pen = penetration_loss(self.sdf(pts[:, 1:].reshape(-1, 3)))
        total = image + cfg.penetration_weight * pen
        terms = dict(sums, image=float(image.detach()), penetration=float(pen.detach()))
        if self.geometry is not None:
            line, volume = self.geometry_terms(fit_pts)
            total = total + cfg.line_weight * line + cfg.volume_weight * volume
            terms.update(line=float(line.detach()), volume=float(volume.detach()))
        terms["view_losses"] = [round(float(x), 5) for x in losses.detach()]
        terms["view_weights"] = [round(float(x), 4) for x in weights]
        return total, terms

    def geometry_terms(self, pts: torch.Tensor):
        """``(line, volume)`` of ``pts (n, l, 3)`` (fitting frame): the line
        field against the strands' segment midpoints, the volume against every
        point (:class:`recon.geometry.field.GeometryTerms`)."""
        seg = pts[:, 1:] - pts[:, :-1]
        mid = 0.5 * (pts[:, 1:] + pts[:, :-1])
        direction = seg / seg.norm(dim=-1, keepdim=True).clamp(min=1e-9)
        line = self.geometry.line(mid.reshape(-1, 3), direction.reshape(-1, 3))
        return line, self.geometry.outside(pts.reshape(-1, 3))


def candidate_score(objective: Objective, strands: torch.Tensor, present: torch.Tensor) -> float:
    """The rank of a starting hairstyle (lower is better): ``objective`` on
    ``strands (T, 100, 3)`` / ``present (T,)`` with coverage weighted
    ``candidate_coverage_weight`` instead of the fitting weight, so that mask
    left uncovered costs as much as hair outside it; ``inf`` when all bald."""
    if not bool(present.any()):
        return float("inf")
    cfg = objective.cfg
    total, terms = objective(strands, present)
    return float(total) + (cfg.candidate_coverage_weight - cfg.coverage_weight) * terms["coverage"]


def spread_views(cameras, k: int) -> list[int]:
    """Indices of ``k`` of ``cameras`` whose optical axes are spread over the
    sphere of directions (farthest-point order from the first camera): a small
    subset that still sees the hair from every side."""
    axes = np.stack([np.asarray(c.R, np.float64)[2] for c in cameras])
    chosen = [0]
    angle = np.full(len(axes), np.inf)
    while len(chosen) < min(k, len(axes)):
        angle = np.minimum(angle, np.arccos(np.clip(axes @ axes[chosen[-1]], -1.0, 1.0)))
        chosen.append(int(np.argmax(angle)))
    return sorted(chosen)


def drift(strands: torch.Tensor, anchor: torch.Tensor) -> torch.Tensor:
    """Mean squared distance (cm²) between strand points and the stage's
    starting strands ``(T, 100, 3)``: a trust region around the initialisation."""
    return ((strands - anchor) * 100.0).square().sum(-1).mean()
