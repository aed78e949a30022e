"""The template head: mesh, scalp, scalp UV maps and signed distance field.

The head is the project's own, made by code: a smooth union of a cranium,
a face/jaw, a neck, a nose and two ears (an implicit function, negative
inside), triangulated by shooting the rays of a subdivided icosahedron from a
point inside the head to the outermost crossing of the surface. The mesh is
therefore watertight and star-shaped around that point.

Scalp UV
    A texel ``(row, col)`` of a ``(H, W)`` map has UV ``((col + 0.5) / W,
    (row + 0.5) / H)``. UV maps to a direction by an azimuthal equidistant
    projection around an axis through the crown (tilted back from +y); the
    root is where that ray from the head centre leaves the head. Row 0 is at
    the forehead, the last row at the nape; column 0 on the subject's right
    (-x). The projection is left/right symmetric: the mirror of texel
    ``(r, c)`` is ``(r, W - 1 - c)``.

Scalp mask
    A texel is on the scalp when its direction is inside the projection disc
    and its root lies above the hairline, a height above the ear canals that
    varies with the azimuth around the head (forehead, temples, sideburns,
    above and behind the ears, nape). The mask is fixed; a hairstyle's
    baldness map is separate.

Sizes (measured by ``tests/prior/test_head.py``): breadth ~0.155 m, length ~0.195
m above the ears, vertex to chin ~0.23 m; about 310 guide texels at 24 x 32
and 25K at 216 x 288.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from prior.sdf import SDFGrid, mesh_unsigned_distance

GUIDE_RES = (24, 32)
DENSE_RES = (216, 288)

_HEAD_VERSION = 1  # bump when the construction below changes (invalidates caches)


@dataclass(frozen=True)
class HeadShape:
    """Parameters of the template head (metres, head frame of ``prior``).

    Ellipsoids are ``(centre, radii)``; the neck is a capsule ``(top, bottom,
    radius)``. The hairline is ``(azimuth_deg, height_m)`` knots: azimuth
    ``atan2(x, z)`` in degrees (0 = face, 90 = the subject's side, 180 = back),
    height = the lowest scalp y at that azimuth.
    """

    cranium: tuple = ((0.0, 0.03, -0.005), (0.0775, 0.10, 0.0975))
    face: tuple = ((0.0, -0.035, 0.03), (0.062, 0.068, 0.068))
    nose: tuple = ((0.0, -0.012, 0.098), (0.013, 0.026, 0.02))
    ear: tuple = ((0.074, 0.0, -0.01), (0.012, 0.03, 0.017))  # mirrored to -x
    neck: tuple = ((0.0, 0.0, -0.015), (0.0, -0.17, -0.025), 0.055)
    blend: tuple = (("face", 0.02), ("neck", 0.03), ("nose", 0.008), ("ear", 0.008))
    hairline: tuple = (
        (0.0, 0.088),
        (25.0, 0.082),
        (45.0, 0.062),
        (60.0, 0.052),
        (68.0, 0.008),
        (76.0, 0.004),
        (84.0, 0.040),
        (100.0, 0.045),
        (112.0, -0.015),
        (135.0, -0.05),
        (180.0, -0.065),
    )
    centre: tuple = (0.0, 0.0, 0.0)  # rays for the mesh and the scalp start here
    uv_tilt_deg: float = 42.0  # projection axis tilted from +y towards -z (crown)
    uv_max_angle_deg: float = 116.0  # polar angle at the rim of the UV disc
    mesh_subdivisions: int = 5
    sdf_spacing: float = 0.004
    sdf_margin: float = 0.04

    def key(self) -> str:
        blob = json.dumps([_HEAD_VERSION, asdict(self)], sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def _ellipsoid(p: np.ndarray, centre, radii) -> np.ndarray:
    """Approximate signed distance to an ellipsoid (exact on the surface)."""
    q = p - np.asarray(centre)
    r = np.asarray(radii)
    k0 = np.linalg.norm(q / r, axis=-1)
    k1 = np.maximum(np.linalg.norm(q / (r * r), axis=-1), 1e-9)
    return k0 * (k0 - 1.0) / k1


def _capsule(p: np.ndarray, top, bottom, radius) -> np.ndarray:
    a, b = np.asarray(top), np.asarray(bottom)
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1) - radius


def _smooth_union(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def head_implicit(shape: HeadShape, p: np.ndarray) -> np.ndarray:
    """Implicit head function at ``p (..., 3)``: negative inside, zero on the surface.

    Close to a signed distance near the surface but not exact; use the
    :class:`SDFGrid` of :class:`TemplateHead` for distances.
    """
    p = np.asarray(p, dtype=np.float64)
    k = dict(shape.blend)
    d = _smooth_union(_ellipsoid(p, *shape.cranium), _ellipsoid(p, *shape.face), k["face"])
    d = _smooth_union(d, _capsule(p, *shape.neck), k["neck"])
    d = _smooth_union(d, _ellipsoid(p, *shape.nose), k["nose"])
    ear_c, ear_r = shape.ear
    mirrored = (-ear_c[0], ear_c[1], ear_c[2])
    ears = np.minimum(_ellipsoid(p, ear_c, ear_r), _ellipsoid(p, mirrored, ear_r))
    return _smooth_union(d, ears, k["ear"])


def _outermost_crossing(
    shape: HeadShape, directions: np.ndarray, max_t: float = 0.3, step: float = 0.004
) -> np.ndarray:
    """Distance along each unit ray from ``shape.centre`` to where it leaves the head."""
    c = np.asarray(shape.centre)
    ts = np.arange(0.0, max_t + step, step)
    out = np.empty(len(directions))
    for s in range(0, len(directions), 8192):
        d = directions[s : s + 8192]
        f = head_implicit(shape, c + ts[None, :, None] * d[:, None, :])  # (M, T)
        inside = f < 0
        last = inside.shape[1] - 1 - np.argmax(inside[:, ::-1], axis=1)
        lo, hi = ts[last], ts[np.minimum(last + 1, len(ts) - 1)]
        for _ in range(24):  # bisection to ~0.2 nm
            mid = 0.5 * (lo + hi)
            neg = head_implicit(shape, c + mid[:, None] * d) < 0
            lo, hi = np.where(neg, mid, lo), np.where(neg, hi, mid)
        out[s : s + 8192] = 0.5 * (lo + hi)
    return out


def _implicit_normals(shape: HeadShape, p: np.ndarray, h: float = 1e-4) -> np.ndarray:
    g = np.stack(
        [head_implicit(shape, p + h * e) - head_implicit(shape, p - h * e) for e in np.eye(3)],
        axis=-1,
    )
    return g / np.linalg.norm(g, axis=-1, keepdims=True)


def uv_directions(shape: HeadShape, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions for scalp UVs.

    Args:
        uv: ``(..., 2)`` in [0, 1]: (column fraction, row fraction).

    Returns:
        ``(..., 3)`` directions and a ``(...,)`` bool, True inside the UV disc.
    """
    uv = np.asarray(uv, dtype=np.float64)
    a = 2.0 * uv[..., 0] - 1.0  # -1 subject's right .. +1 left
    b = 2.0 * uv[..., 1] - 1.0  # -1 forehead .. +1 nape
    rho = np.hypot(a, b)
    theta = np.radians(shape.uv_max_angle_deg) * rho
    tilt = np.radians(shape.uv_tilt_deg)
    axis = np.array([0.0, np.cos(tilt), -np.sin(tilt)])
    front = np.array([0.0, np.sin(tilt), np.cos(tilt)])
    safe = np.where(rho > 0, rho, 1.0)
    side = (a / safe)[..., None] * np.array([1.0, 0.0, 0.0]) - (b / safe)[..., None] * front
    d = np.cos(theta)[..., None] * axis + np.sin(theta)[..., None] * side
    return d / np.linalg.norm(d, axis=-1, keepdims=True), rho <= 1.0


def above_hairline(shape: HeadShape, points: np.ndarray) -> np.ndarray:
    """``(...,)`` True where surface ``points (..., 3)`` are above the hairline."""
    p = np.asarray(points)
    azimuth = np.degrees(np.abs(np.arctan2(p[..., 0], p[..., 2])))
    knots = np.asarray(shape.hairline)
    return p[..., 1] > np.interp(azimuth, knots[:, 0], knots[:, 1])


@dataclass
class ScalpMap:
    """The scalp sampled on a regular UV grid.

    Attributes:
        mask: ``(H, W)`` bool, texels on the scalp.
        positions: ``(H, W, 3)`` root positions in metres (zero outside the
            UV disc).
        normals: ``(H, W, 3)`` outward unit normals.
        uv: ``(H, W, 2)`` texel-centre UVs.
    """

    mask: np.ndarray
    positions: np.ndarray
    normals: np.ndarray
    uv: np.ndarray

    @property
    def resolution(self) -> tuple[int, int]:
        return self.mask.shape

    @property
    def num_roots(self) -> int:
        return int(self.mask.sum())

    def roots(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Root positions ``(R, 3)``, normals ``(R, 3)`` and UVs ``(R, 2)`` of the
        scalp texels, in row-major texel order."""
        return self.positions[self.mask], self.normals[self.mask], self.uv[self.mask]


def texel_uv(resolution: tuple[int, int]) -> np.ndarray:
    """``(H, W, 2)`` UVs of the texel centres of an ``(H, W)`` map."""
    h, w = resolution
    col, row = np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h)
    return np.stack([col, row], axis=-1)


class TemplateHead:
    """The template head with its scalp and SDF.

    Use :func:`template_head` to get the shared, cached instance. Building one
    takes a few seconds; the result is cached on disk (see :func:`cache_dir`).

    Attributes:
        shape: the :class:`HeadShape` it was built from.
        mesh: watertight ``trimesh.Trimesh`` in metres.
        sdf: :class:`SDFGrid` of the mesh.
    """

    def __init__(self, shape: HeadShape | None = None, use_cache: bool = True) -> None:
        self.shape = shape or HeadShape()
        path = cache_dir() / f"template_head_{self.shape.key()}.npz"
        data = None
        if use_cache and path.exists():
            try:
                data = dict(np.load(path))
            except (OSError, ValueError):
                data = None  # a damaged cache file is rebuilt
        if data is None:
            data = self._build()
            if use_cache:
                _atomic_savez(path, data)
        self.mesh = trimesh.Trimesh(data["vertices"], data["faces"], process=False)
        self.sdf = SDFGrid(
            torch.from_numpy(data["sdf_values"]),
            torch.from_numpy(data["sdf_origin"]),
            float(data["sdf_spacing"]),
        )
        self._scalp = {
            GUIDE_RES: ScalpMap(*(data[f"guide_{k}"] for k in ("mask", "pos", "nrm", "uv"))),
            DENSE_RES: ScalpMap(*(data[f"dense_{k}"] for k in ("mask", "pos", "nrm", "uv"))),
        }

    def _build(self) -> dict[str, np.ndarray]:
        shape = self.shape
        sphere = trimesh.creation.icosphere(subdivisions=shape.mesh_subdivisions)
        dirs = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
        radius = _outermost_crossing(shape, dirs)
        vertices = np.asarray(shape.centre) + radius[:, None] * dirs
        faces = np.asarray(sphere.faces)
        data = {"vertices": vertices.astype(np.float64), "faces": faces.astype(np.int64)}

        lo = vertices.min(axis=0) - shape.sdf_margin
        hi = vertices.max(axis=0) + shape.sdf_margin
        n = np.ceil((hi - lo) / shape.sdf_spacing).astype(int) + 1
        axes = [lo[i] + shape.sdf_spacing * np.arange(n[i]) for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        implicit = head_implicit(shape, grid)
        # Exact distances in a band around the surface; farther out the distance
        # to the nearest vertex (off by at most an edge length) is plenty.
        band = np.abs(implicit) < 0.02
        dist = cKDTree(vertices).query(grid)[0]
        dist[band] = mesh_unsigned_distance(grid[band], vertices, faces, candidates=8)
        sign = np.where(implicit < 0, -1.0, 1.0)
        data["sdf_values"] = (sign * dist).reshape(*n).astype(np.float32)
        data["sdf_origin"] = lo.astype(np.float32)
        data["sdf_spacing"] = np.float64(shape.sdf_spacing)

        for name, res in (("guide", GUIDE_RES), ("dense", DENSE_RES)):
            uv = texel_uv(res)
            pos, nrm, in_disc = self._scalp_points(uv)
            data[f"{name}_mask"] = in_disc & above_hairline(shape, pos)
            data[f"{name}_pos"] = pos.astype(np.float32)
            data[f"{name}_nrm"] = nrm.astype(np.float32)
            data[f"{name}_uv"] = uv.astype(np.float32)
        return data

    def _scalp_points(self, uv: np.ndarray):
        """Positions and normals where the UV rays leave the head (zeros outside
        the UV disc, where no ray is cast), and the in-disc flags."""
        d, in_disc = uv_directions(self.shape, uv)
        pos = np.zeros(d.shape)
        nrm = np.zeros(d.shape)
        rays = d[in_disc]
        r = _outermost_crossing(self.shape, rays)
        pos[in_disc] = np.asarray(self.shape.centre) + r[:, None] * rays
        nrm[in_disc] = _implicit_normals(self.shape, pos[in_disc])
        return pos, nrm, in_disc

    def scalp(self, resolution: tuple[int, int] = GUIDE_RES) -> ScalpMap:
        """The scalp map at ``resolution`` (24 x 32 and 216 x 288 are cached)."""
        resolution = tuple(resolution)
        if resolution not in self._scalp:
            uv = texel_uv(resolution)
            pos, nrm, in_disc = self._scalp_points(uv)
            self._scalp[resolution] = ScalpMap(
                in_disc & above_hairline(self.shape, pos),
                pos.astype(np.float32),
                nrm.astype(np.float32),
                uv.astype(np.float32),
            )
        return self._scalp[resolution]

    def scalp_points(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Root positions, normals and on-scalp flags for arbitrary UVs.

        Args:
            uv: ``(..., 2)`` in [0, 1].

        Returns:
            ``(..., 3)`` positions, ``(..., 3)`` normals, ``(...,)`` bool (on the
            scalp: inside the UV disc and above the hairline).
        """
        pos, nrm, in_disc = self._scalp_points(np.asarray(uv, dtype=np.float64))
        return pos, nrm, in_disc & above_hairline(self.shape, pos)

    def measurements(self) -> dict[str, float]:
        """Head breadth and length above the ears and vertex-to-chin height (metres)."""
        v = self.mesh.vertices
        upper = v[v[:, 1] > 0.04]
        return {
            "breadth_m": float(np.ptp(upper[:, 0])),
            "length_m": float(np.ptp(upper[:, 2])),
            # the chin is the lowest point of the face, in front of the neck
            "vertex_to_chin_m": float(v[:, 1].max() - v[(v[:, 2] > 0.05), 1].min()),
        }


def cache_dir() -> Path:
    """Where derived assets are cached: ``$GROOMFIT_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/groomfit``, else ``~/.cache/groomfit``."""
    env = os.environ.get("GROOMFIT_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "groomfit"


def _atomic_savez(path: Path, data: dict[str, np.ndarray]) -> None:
    from prior.formats.common import FormatError, atomic_output

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(path) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, **data)
    except (OSError, FormatError):
        pass  # a read-only cache only costs a rebuild next time


@lru_cache(maxsize=4)
def template_head(shape: HeadShape | None = None) -> TemplateHead:
    """The shared template head (built once per process, cached on disk)."""
    return TemplateHead(shape)
