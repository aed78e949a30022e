"""The multi-view geometry as 3D loss terms of the fit.

:class:`GeometryTerms` turns a :class:`recon.geometry.HairGeometry` into two
differentiable penalties on strand points (fit frame, metres):

* :meth:`GeometryTerms.line`: every line point should be explained by a
  strand: the strand point nearest to it (a k-d tree of the current points,
  rebuilt per call; the match is not differentiated) should lie on the line
  point's *line* (it may slide along the strand) under the Cauchy kernel
  ``log(1 + r² / σ²)`` (its pull decays as ``1 / r``: a strand a centimetre
  off still moves, a wrong line point cannot dominate), and run along its
  tangent (the sine² of the angle, bounded as ``s / (s + 0.1)`` and counted
  only near the line). Only the nearest strand answers each line point, so
  the hair beneath the surface is left to the other terms: pulling every
  strand point to its nearest line point would flatten the groom onto its
  outer layer.
* :meth:`GeometryTerms.outside`: the distance (mm, Huber: squared within one
  voxel, linear beyond, like the 2D outside term) of a point outside the hair
  volume, read trilinearly from the volume's distance transform. A stray
  strand far outside (a flyaway the masks missed, a wrong start) is pulled
  back at a bounded rate instead of dominating the fit.

Together they add the depth evidence the 2D terms lack (how much that helps:
benchmarks/GEOMETRY_FIT.md).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["GeometryTerms"]

_MARGIN = 0.02  # metres of grid kept around the hair volume's bounds


class GeometryTerms:
    """Line-field and volume penalties of strand points.

    Args:
        geometry: the capture's :class:`recon.geometry.HairGeometry` (fit frame).
        sigma: the robust kernel's scale (metres) for the distance to a line;
            the angle term uses ``sin² = 0.1`` (18°) as its scale.
        max_lines: line points used (every k-th), bounding each call's k-d
            tree queries.
        device: where the tables live.
    """

    def __init__(self, geometry, sigma: float = 0.002, max_lines: int = 20000,
                 device="cpu") -> None:  # fmt: skip
        from scipy.ndimage import distance_transform_edt

        vol = geometry.volume
        lo, hi = vol.bounds()
        lo, hi = lo - _MARGIN, hi + _MARGIN
        self.voxel = float(vol.voxel)
        shape = np.maximum(np.ceil((hi - lo) / self.voxel).astype(int), 1)
        self.origin = lo + 0.5 * self.voxel  # centre of cell (0, 0, 0)
        self.shape = tuple(int(s) for s in shape)
        self.sigma = float(sigma)
        # the volume resampled onto this grid (nearest cell), then its exterior distance
        occ = np.zeros(self.shape, dtype=bool)
        src = np.argwhere(vol.occupied)
        cells = np.round((vol.centres(src) - self.origin) / self.voxel).astype(int)
        ok = ((cells >= 0) & (cells < shape)).all(1)
        occ[tuple(cells[ok].T)] = True
        outside = distance_transform_edt(~occ) * self.voxel
        self.outside_grid = torch.as_tensor(outside, dtype=torch.float32, device=device)
        # at most max_lines line points: every k-th, spread over the whole field
        order = np.arange(0, len(geometry.points), max(1, -(-len(geometry.points) // max_lines)))
        self.points = torch.as_tensor(geometry.points[order], dtype=torch.float32, device=device)
        self.tangents = torch.as_tensor(geometry.tangents[order], dtype=torch.float32,
                                        device=device)  # fmt: skip
        self.lo = torch.as_tensor(lo, dtype=torch.float32, device=device)
        self.hi = torch.as_tensor(hi, dtype=torch.float32, device=device)

    def line(self, points: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
        """Mean robust penalty (>= 0) over the line points of the strand point
        nearest to each: ``points (N, 3)`` with unit segment ``directions (N, 3)``
        (undirected); 0 for no point or no line.

        The angle term is weighted by the match's closeness, held fixed in the
        gradient: a badly turned segment is turned, never pushed away from the
        line to escape the weight."""
        from scipy.spatial import cKDTree

        if not len(points) or not len(self.points):
            return points.sum() * 0.0
        tree = cKDTree(points.detach().cpu().double().numpy())
        _, i = tree.query(self.points.cpu().double().numpy())
        i = torch.as_tensor(i, device=points.device)
        x, d = points[i], directions[i]
        q, n = self.points.to(points.dtype), self.tangents.to(points.dtype)
        r = x - q
        perp = r - (r * n).sum(-1, keepdim=True) * n
        d2 = perp.square().sum(-1)
        s2 = self.sigma**2
        sin2 = (1 - (d * n).sum(-1).square()).clamp(min=0)
        close = s2 / (r.detach().square().sum(-1) + s2)  # the angle counts near the line only
        return (torch.log1p(d2 / s2) + close * sin2 / (sin2 + 0.1)).mean()

    def outside(self, points: torch.Tensor) -> torch.Tensor:
        """Mean Huber distance (mm; quadratic up to one voxel) of ``points (N, 3)``
        outside the hair volume."""
        if not len(points):
            return points.sum() * 0.0
        size = torch.as_tensor(self.shape, dtype=points.dtype, device=points.device)
        origin = torch.as_tensor(self.origin, dtype=points.dtype, device=points.device)
        idx = (points - origin) / self.voxel  # cell coordinates
        g = 2 * idx / (size - 1).clamp(min=1) - 1  # grid_sample wants (z, y, x) = reversed axes
        grid = g.flip(-1).reshape(1, -1, 1, 1, 3)
        inner = F.grid_sample(self.outside_grid[None, None].to(points.dtype), grid,
                              align_corners=True, padding_mode="border").reshape(-1)  # fmt: skip
        lo, hi = self.lo.to(points.dtype), self.hi.to(points.dtype)
        beyond = (torch.relu(lo - points) + torch.relu(points - hi)).norm(dim=-1)
        delta = self.voxel * 1000
        return F.huber_loss((inner + beyond) * 1000, torch.zeros_like(inner), delta=delta)
