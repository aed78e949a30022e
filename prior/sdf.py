"""Signed distance fields: exact mesh distances and a differentiable grid.

* :func:`closest_point_on_triangles` -- the exact reference (Ericson,
  "Real-Time Collision Detection", 5.1.5), vectorised in numpy.
* :func:`mesh_unsigned_distance` -- exact distance to a triangle mesh from a
  KD-tree of candidate triangles.
* :class:`SDFGrid` -- a precomputed grid sampled trilinearly in torch,
  differentiable in the query points; used for penetration queries.
* :func:`penetration_depth` -- how deep points lie inside, the training
  losses' penetration term.

Sign convention: negative inside, positive outside, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Closest point to each ``p`` on the triangle ``(a, b, c)`` (row-wise).

    Args:
        p, a, b, c: ``(M, 3)`` float64.

    Returns:
        ``(M, 3)`` closest points.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in = vb / denom
        w_in = vc / denom
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    out = a + v_in[:, None] * ab + w_in[:, None] * ac  # interior (default)
    # Region tests in reverse priority so that earlier (vertex) regions win.
    regions = [
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), b + t_bc[:, None] * (c - b)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + t_ac[:, None] * ac),
        ((d6 >= 0) & (d5 <= d6), c),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + t_ab[:, None] * ab),
        ((d3 >= 0) & (d4 <= d3), b),
        ((d1 <= 0) & (d2 <= 0), a),
    ]
    for mask, value in regions:
        out = np.where(mask[:, None], value, out)
    return out


def mesh_unsigned_distance(
    points: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    candidates: int = 16,
    chunk: int = 65536,
) -> np.ndarray:
    """Distance from each point to a triangle mesh.

    The closest triangle is searched among the ``candidates`` triangles whose
    centroids are nearest; for a mesh of well-shaped triangles that is exact
    near the surface (where it matters) and a tight upper bound far away.

    Args:
        points: ``(M, 3)``.
        vertices: ``(V, 3)``; faces: ``(F, 3)`` int.

    Returns:
        ``(M,)`` float64 distances, in the units of the inputs.
    """
    points = np.asarray(points, dtype=np.float64)
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]  # (F, 3, 3)
    tree = cKDTree(tri.mean(axis=1))
    k = min(candidates, len(tri))
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s : s + chunk]
        _, idx = tree.query(p, k=k)
        idx = idx.reshape(len(p), k)
        pp = np.repeat(p, k, axis=0)
        t = tri[idx.reshape(-1)]
        q = closest_point_on_triangles(pp, t[:, 0], t[:, 1], t[:, 2])
        out[s : s + chunk] = np.linalg.norm(pp - q, axis=1).reshape(len(p), k).min(axis=1)
    return out


@dataclass
class SDFGrid:
    """A signed distance field on a regular grid.

    Attributes:
        values: ``(nx, ny, nz)`` float32 tensor, ``values[i, j, k]`` is the
            signed distance at ``origin + spacing * (i, j, k)`` (metres).
        origin: ``(3,)`` position of sample ``(0, 0, 0)``.
        spacing: grid step in metres.
    """

    values: torch.Tensor
    origin: torch.Tensor
    spacing: float

    def __post_init__(self) -> None:
        self.values = torch.as_tensor(self.values, dtype=torch.float32)
        self.origin = torch.as_tensor(self.origin, dtype=torch.float32).reshape(3)
        if self.values.ndim != 3 or min(self.values.shape) < 2:
            raise ValueError("SDFGrid.values must be (nx, ny, nz) with every size >= 2")

    def to(self, device=None, dtype=None) -> SDFGrid:
        grid = SDFGrid(self.values, self.origin, self.spacing)
        grid.values = self.values.to(device=device, dtype=dtype)
        grid.origin = self.origin.to(device=device, dtype=dtype)
        return grid

    @property
    def upper(self) -> torch.Tensor:
        """``(3,)`` position of the last sample."""
        size = torch.tensor(self.values.shape, dtype=self.origin.dtype, device=self.origin.device)
        return self.origin + (size - 1) * self.spacing

    def _box(self, points: torch.Tensor):
        """Values, clamped points, grid coordinates and outside distance for ``points``."""
        if points.shape[-1] != 3:
            raise ValueError(f"points must be (..., 3), got {tuple(points.shape)}")
        values = self.values.to(device=points.device, dtype=points.dtype)
        origin = self.origin.to(device=points.device, dtype=points.dtype)
        upper = self.upper.to(device=points.device, dtype=points.dtype)
        inside_box = torch.maximum(torch.minimum(points, upper), origin)
        outside = (points - inside_box).norm(dim=-1)
        return values, origin, upper, inside_box, outside

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance at ``points (..., 3)`` -> ``(...,)``, trilinear.

        Outside the grid the value at the nearest grid point plus the distance
        to the grid box is returned (a conservative, continuous extension).
        Gradients flow to ``points``; the result follows their device and dtype.
        This is the fast path (``grid_sample``); :meth:`reference` is the
        plain gather implementation it is tested against.
        """
        values, origin, upper, inside_box, outside = self._box(points)
        g = 2.0 * (inside_box - origin) / (upper - origin) - 1.0  # (..., 3) in [-1, 1]
        # grid_sample wants (N, C, D, H, W) with the last grid coordinate on D:
        # our (x, y, z) grid becomes (z, y, x) = (D, H, W).
        vol = values.permute(2, 1, 0)[None, None]
        flat = g.reshape(1, -1, 1, 1, 3)
        out = torch.nn.functional.grid_sample(
            vol, flat, mode="bilinear", padding_mode="border", align_corners=True
        )
        return out.reshape(points.shape[:-1]) + outside

    def reference(self, points: torch.Tensor) -> torch.Tensor:
        """The same field as :meth:`__call__`, by explicit corner gathers."""
        values, origin, _, inside_box, outside = self._box(points)
        x = (inside_box - origin) / self.spacing  # continuous grid coordinates
        size = torch.tensor(values.shape, device=points.device)
        i0 = torch.minimum(x.detach().floor().long(), size - 2).clamp(min=0)
        f = x - i0.to(x.dtype)  # (..., 3) in [0, 1]
        flat = values.reshape(-1)
        ny, nz = values.shape[1], values.shape[2]

        def corner(di: int, dj: int, dk: int) -> torch.Tensor:
            idx = ((i0[..., 0] + di) * ny + (i0[..., 1] + dj)) * nz + (i0[..., 2] + dk)
            return flat[idx]

        fx, fy, fz = f.unbind(-1)
        c00 = corner(0, 0, 0) * (1 - fz) + corner(0, 0, 1) * fz
        c01 = corner(0, 1, 0) * (1 - fz) + corner(0, 1, 1) * fz
        c10 = corner(1, 0, 0) * (1 - fz) + corner(1, 0, 1) * fz
        c11 = corner(1, 1, 0) * (1 - fz) + corner(1, 1, 1) * fz
        c0 = c00 * (1 - fy) + c01 * fy
        c1 = c10 * (1 - fy) + c11 * fy
        return c0 * (1 - fx) + c1 * fx + outside

    def gradient(self, points: torch.Tensor) -> torch.Tensor:
        """``(..., 3)`` gradient of the field at ``points (..., 3)`` (not normalised)."""
        with torch.enable_grad():
            p = points.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(self(p).sum(), p)
        return g


def penetration_depth(sdf, points: torch.Tensor, clearance: float = 0.0) -> torch.Tensor:
    """Depth (metres, >= 0) of ``points (..., 3)`` below the surface
    ``clearance`` metres outside the zero level of ``sdf`` (a callable such as
    :class:`SDFGrid`, negative inside); 0 beyond it. Shape ``(...)``,
    differentiable in the points where positive."""
    return (clearance - sdf(points.reshape(-1, 3))).clamp(min=0.0).reshape(points.shape[:-1])
