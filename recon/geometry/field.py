"""The multi-view geometry as 3D loss terms of the fit.

:class:`GeometryTerms` turns a :class:`recon.geometry.HairGeometry` into two
differentiable penalties on strand points (fit frame, metres):

* :meth:`GeometryTerms.line`: a strand point that some view sees in front
  should lie on the line field and run along it. Each point is matched to the
  line point nearest to it (looked up in a voxel grid of nearest-point indices,
  precomputed once; the match is not differentiated) and scored by its
  distance to that point's *line* (it may slide along the strand) and the sine²
  of the angle between its segment and the line's tangent, both under the
  Geman-McClure kernel ``r² / (r² + σ²)``: points far from every line point
  (hair the views did not reconstruct, a wrong match) feel no pull.
* :meth:`GeometryTerms.outside`: the distance (mm, Huber: squared within one
  voxel, linear beyond, like the 2D outside term) of a point outside the hair
  volume, read trilinearly from the volume's distance transform. A stray
  strand far outside (a flyaway the masks missed, a wrong start) is pulled
  back at a bounded rate instead of dominating the fit.

Together they fix the depth that the 2D terms leave free.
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
        device: where the lookup tables live.
    """

    def __init__(self, geometry, sigma: float = 0.002, device="cpu") -> None:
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
        # nearest line point of every cell: the most confident point in a cell
        # represents it, the distance transform's indices spread it
        pts = np.asarray(geometry.points, np.float64)
        tan = np.asarray(geometry.tangents, np.float64)
        order = np.argsort(-np.asarray(geometry.confidence), kind="stable")
        cell = np.round((pts[order] - self.origin) / self.voxel).astype(int)
        inside = ((cell >= 0) & (cell < shape)).all(1)
        order, cell = order[inside], cell[inside]
        owner = np.full(self.shape, -1, dtype=np.int64)
        flat = np.ravel_multi_index(tuple(cell.T), self.shape)
        _, first = np.unique(flat, return_index=True)
        owner.reshape(-1)[flat[first]] = order[first]
        self.count = int(len(first))
        if self.count:
            near = distance_transform_edt(owner < 0, return_distances=False, return_indices=True)
            nearest = owner[tuple(near)]
        else:
            nearest = np.zeros(self.shape, dtype=np.int64)
        self.nearest = torch.as_tensor(nearest.reshape(-1), device=device)
        self.points = torch.as_tensor(pts, dtype=torch.float32, device=device)
        self.tangents = torch.as_tensor(tan, dtype=torch.float32, device=device)
        self.lo = torch.as_tensor(lo, dtype=torch.float32, device=device)
        self.hi = torch.as_tensor(hi, dtype=torch.float32, device=device)

    def _cells(self, x: torch.Tensor) -> torch.Tensor:
        """Flat index of the grid cell nearest to each of ``x (N, 3)``."""
        origin = torch.as_tensor(self.origin, dtype=x.dtype, device=x.device)
        ijk = torch.round((x.detach() - origin) / self.voxel).long()
        shape = torch.as_tensor(self.shape, device=x.device)
        ijk = torch.minimum(ijk.clamp(min=0), shape - 1)
        return (ijk[:, 0] * self.shape[1] + ijk[:, 1]) * self.shape[2] + ijk[:, 2]

    def line(self, points: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
        """Mean robust line-field penalty in [0, 2) of ``points (N, 3)`` with unit
        segment ``directions (N, 3)`` (undirected); 0 for no point or no line.

        The angle term is weighted by the point's closeness to its line point,
        held fixed in the gradient: a badly turned segment is turned, never
        pushed away from the line to escape the weight."""
        if not len(points) or not self.count:
            return points.sum() * 0.0
        j = self.nearest[self._cells(points)]
        q, n = self.points[j].to(points.dtype), self.tangents[j].to(points.dtype)
        r = points - q
        perp = r - (r * n).sum(-1, keepdim=True) * n
        d2 = perp.square().sum(-1)
        s2 = self.sigma**2
        sin2 = (1 - (directions * n).sum(-1).square()).clamp(min=0)
        close = s2 / (r.detach().square().sum(-1) + s2)  # the angle counts near the line only
        return (d2 / (d2 + s2) + close * sin2 / (sin2 + 0.1)).mean()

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
