"""The view-independent part of a synthetic capture: render settings, and per
point shading terms (albedo jitter, key-light and sky transmittance through the
hair from deep shadow maps)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from prior import GroomfitError

__all__ = ["RenderConfig", "Scene", "make_scene"]


@dataclass
class RenderConfig:
    """Settings of a synthetic capture (the defaults are the benchmark's)."""

    views: int = 16
    size: int = 512  # square images, pixels
    elevations_deg: tuple[float, ...] = (-10.0, 20.0, 50.0)  # camera rings
    distance: float = 0.85  # camera distance to the look-at point, metres
    target: tuple[float, float, float] = (0.0, -0.05, 0.0)  # look-at point, head frame
    fov_deg: float = 30.0
    supersample: int = 2  # render at this factor, then average down
    hair_albedo: tuple[float, float, float] = (0.16, 0.085, 0.045)  # linear RGB, mid brown
    albedo_jitter: float = 0.15  # per-strand log-normal brightness spread
    clump_jitter: float = 0.45  # the same for clumps of neighbouring roots (visible wisps)
    clump_size: float = 0.005  # metres: roots closer than about this share a clump
    hue_jitter: float = 0.06  # per-strand, per-channel spread
    skin_albedo: tuple[float, float, float] = (0.62, 0.42, 0.33)
    background: tuple[float, float, float] = (0.42, 0.44, 0.47)  # linear RGB backdrop
    light_dir: tuple[float, float, float] = (0.45, 0.75, 0.5)  # towards the key light
    light_intensity: float = 2.6
    ambient: float = 0.55
    specular: float = 0.35  # primary (white) lobe strength
    shininess: float = 60.0
    secondary: float = 0.5  # secondary (coloured) lobe strength, relative
    shadow_tau: float = 0.004  # metres of hair in which light falls to 1/e
    noise: float = 0.01  # sensor noise std of the 8-bit image (0-1 scale)
    seed: int = 0


@dataclass
class Scene:
    """A groom and a head mesh in one world frame, with per-point shading
    terms precomputed (they do not depend on the view).

    Attributes:
        points: ``(N, L, 3)`` strand points, metres.
        vertices, faces: head mesh ``(V, 3)`` float, ``(F, 3)`` int.
        albedo: ``(N, L, 3)`` linear hair albedo.
        key_light: ``(N, L)`` transmittance of the key light at each point.
        sky: ``(N, L)`` ambient visibility at each point.
        vertex_normals: ``(V, 3)`` unit normals of the head mesh.
        head_key_light: ``(V,)`` key-light transmittance at head vertices.
        head_sky: ``(V,)`` ambient visibility at head vertices.
        closed_head: the mesh is a closed, consistently wound volume (back
            faces can be culled).
    """

    points: torch.Tensor
    vertices: torch.Tensor
    faces: torch.Tensor
    albedo: torch.Tensor
    key_light: torch.Tensor
    sky: torch.Tensor
    vertex_normals: torch.Tensor
    head_key_light: torch.Tensor
    head_sky: torch.Tensor
    closed_head: bool
    config: RenderConfig = field(default_factory=RenderConfig)


def _light_basis(direction: np.ndarray) -> np.ndarray:
    d = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[1]) > 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, d)
    x /= np.linalg.norm(x)
    y = np.cross(d, x)
    return np.stack([x, y, d])  # rows: image x, image y, towards the light


def _transmittance(
    points: torch.Tensor, queries: torch.Tensor, direction, tau: float, res: int = 320
) -> torch.Tensor:
    """Deep-shadow transmittance ``exp(-hair_depth / tau)`` at ``queries (Q, 3)``
    for light coming from ``direction``, with the hair ``points (P, 3)`` as
    occluders: the depth is measured from the first hair sample the light
    meets in an orthographic shadow map of ``res``² cells."""
    basis = torch.as_tensor(_light_basis(np.asarray(direction, np.float64)), dtype=points.dtype)
    lp = points @ basis.T
    lq = queries @ basis.T
    lo = torch.minimum(lp[:, :2].amin(0), lq[:, :2].amin(0))
    hi = torch.maximum(lp[:, :2].amax(0), lq[:, :2].amax(0))
    cell_size = float((hi - lo).max()) / (res - 1) + 1e-9

    def cells(x):
        ij = torch.clamp(((x[:, :2] - lo) / cell_size).round().long(), 0, res - 1)
        return ij[:, 1] * res + ij[:, 0]

    top = torch.full((res * res,), -float("inf"), dtype=points.dtype)
    top.scatter_reduce_(0, cells(lp), lp[:, 2], reduce="amax")  # nearest the light
    # a 3x3 max keeps sparse strands from leaking light through empty cells
    top = torch.nn.functional.max_pool2d(top.reshape(1, 1, res, res), 3, 1, 1).reshape(-1)
    # percentage-closer filtering over a 3x3 cell neighbourhood softens the edges
    grid = top.reshape(res, res)
    ij = torch.clamp(((lq[:, :2] - lo) / cell_size).round().long(), 0, res - 1)
    out = torch.zeros(len(lq), dtype=points.dtype)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            near = grid[(ij[:, 1] + di).clamp(0, res - 1), (ij[:, 0] + dj).clamp(0, res - 1)]
            depth = (near - lq[:, 2]).clamp(min=0)
            depth = torch.where(torch.isfinite(depth), depth, torch.zeros_like(depth))
            out += torch.exp(-depth / tau)
    return out / 9


_SKY = ((0.0, 1.0, 0.0), (0.7, 0.5, 0.5), (-0.7, 0.5, 0.5), (0.7, 0.5, -0.5), (-0.7, 0.5, -0.5))


def make_scene(strands: torch.Tensor, head_mesh, config: RenderConfig | None = None) -> Scene:
    """Precompute the view-independent shading of ``strands (N, L, 3)`` on
    ``head_mesh`` (a ``trimesh.Trimesh``; one world frame, metres)."""
    cfg = config or RenderConfig()
    pts = torch.as_tensor(strands, dtype=torch.float32)
    if pts.ndim != 3 or pts.shape[-1] != 3 or pts.shape[1] < 2:
        raise GroomfitError(f"strands must be (N, L >= 2, 3), got {tuple(pts.shape)}")
    if not torch.isfinite(pts).all():
        raise GroomfitError("the groom has non-finite points")
    verts = torch.as_tensor(np.asarray(head_mesh.vertices), dtype=torch.float32)
    rng = np.random.default_rng(cfg.seed)
    n, length, _ = pts.shape
    base = torch.tensor(cfg.hair_albedo, dtype=torch.float32)
    # clumps: roots hashed into a jittered grid of clump_size cells share a brightness,
    # which gives the stripe texture at the few-pixel scale real hair shows
    roots = pts[:, 0].numpy().astype(np.float64)
    cell = np.floor(roots / cfg.clump_size + rng.uniform(0, 1, size=3)).astype(np.int64)
    _, clump = np.unique(cell, axis=0, return_inverse=True)
    clump_value = rng.normal(0, cfg.clump_jitter, size=int(clump.max()) + 1)[clump.reshape(-1)]
    log_bright = rng.normal(0, cfg.albedo_jitter, size=n) + clump_value
    bright = torch.from_numpy(np.exp(log_bright)).float().reshape(n, 1, 1)
    hue = torch.from_numpy(1 + rng.normal(0, cfg.hue_jitter, size=(n, 1, 3))).float()
    along = torch.linspace(0, 1, length)[None, :, None]
    albedo = base * bright * hue * (1 + 0.35 * along)  # tips a little lighter
    flat = pts.reshape(-1, 3)
    occluders = flat[:: max(1, len(flat) // 1_500_000)]
    key = _transmittance(occluders, flat, cfg.light_dir, cfg.shadow_tau).reshape(n, length)
    head_key = _transmittance(occluders, verts, cfg.light_dir, cfg.shadow_tau)
    sky = torch.zeros(n * length)
    head_sky = torch.zeros(len(verts))
    for d in _SKY:
        sky += _transmittance(occluders, flat, d, cfg.shadow_tau * 3, res=160)
        head_sky += _transmittance(occluders, verts, d, cfg.shadow_tau * 3, res=160)
    return Scene(
        points=pts,
        vertices=verts,
        faces=torch.as_tensor(np.asarray(head_mesh.faces), dtype=torch.int64),
        albedo=albedo,
        key_light=key,
        sky=(sky / len(_SKY)).reshape(n, length),
        vertex_normals=torch.tensor(np.array(head_mesh.vertex_normals), dtype=torch.float32),
        head_key_light=head_key,
        head_sky=head_sky / len(_SKY),
        closed_head=bool(head_mesh.is_volume),
        config=cfg,
    )
