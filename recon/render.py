"""Synthetic captures: render a groom on a head into a folder of photos.

The output is what a capture team would hand groomfit, plus the truth:

```
CAPTURE/
  images/view_000.png ...     RGB renders (8-bit sRGB)
  masks/view_000.png ...      hair masks (255 = hair)
  sparse/0/                   COLMAP model (pycolmap): cameras, images, sparse points
  gt/groom.<ext>              the ground-truth groom, in the capture frame
  gt/orient/<stem>_orient.npy ground-truth 2D orientation (float32 H x W, radians in
                              [0, pi), NaN where no hair is visible)
  gt/orient/<stem>_conf.npy   coverage x coherence of the visible hair, in [0, 1]
  gt/head_transform.json      template-head -> capture similarity ({"matrix": 4x4})
  gt/render.json              the render settings
```

How a view is made (everything on the CPU in torch, no GL):

- the head mesh is rasterised into a depth buffer
  (:func:`recon.raster.rasterize_triangles`);
- strands are cut into sub-pixel samples along their projected polylines and
  z-buffered against each other and the head
  (:func:`recon.raster.splat_polylines`); the
  nearest sample per pixel wins, so hair and head occlude properly;
- the winning samples are shaded: per-strand albedo jitter, a Kajiya-Kay
  diffuse + two specular lobes along the strand tangent, and light
  transmittance through the hair from deep shadow maps (a key-light map for
  self-shadowing, a few sky directions for ambient occlusion);
- the head is Lambert-shaded skin that receives the hair's shadow;
- everything is rendered at ``supersample`` times the size and averaged down,
  then a little sensor noise is added.

Ground-truth orientation is the projected tangent of the visible samples,
averaged in doubled-angle space over the supersamples.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from kornia.color import linear_rgb_to_rgb
from tqdm import tqdm

from prior import GroomfitError
from prior.strands import Curves, Strands
from recon.camera import Camera, orbit_cameras, write_colmap
from recon.distortion import project
from recon.raster import rasterize_triangles, splat_polylines

__all__ = [
    "RenderConfig",
    "RenderedView",
    "Scene",
    "make_scene",
    "render_view",
    "render_capture",
    "random_similarity",
]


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
class RenderedView:
    """One rendered view.

    Attributes:
        image: ``(H, W, 3)`` uint8 sRGB.
        mask: ``(H, W)`` bool hair mask.
        orient: ``(H, W)`` float32 radians in [0, pi), NaN where no hair shows.
        conf: ``(H, W)`` float32 coverage x coherence in [0, 1].
        hair_points: ``(P, 3)`` world points of visible hair (a sample).
        head_points: ``(Q, 3)`` world points of visible skin (a sample).
    """

    image: np.ndarray
    mask: np.ndarray
    orient: np.ndarray
    conf: np.ndarray
    hair_points: np.ndarray
    head_points: np.ndarray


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


# ----------------------------------------------------------------------------- shading terms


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


# ----------------------------------------------------------------------------- views


def _screen(points: torch.Tensor, camera: Camera) -> torch.Tensor:
    """``(..., 3)`` world -> ``(..., 3)`` (u, v, depth) by :func:`recon.distortion.project`."""
    uv, z = project(points, camera)
    return torch.cat([uv, z[..., None]], dim=-1)


def _srgb(linear: torch.Tensor) -> torch.Tensor:
    """``(H, W, 3)`` linear RGB -> sRGB, clipped to [0, 1]."""
    return linear_rgb_to_rgb(linear.clamp(0, 1).permute(2, 0, 1)).permute(1, 2, 0)


def _backdrop(cfg: RenderConfig, height: int, width: int) -> torch.Tensor:
    """``(H * W, 3)`` linear RGB of the backdrop, a soft vertical gradient so it is not flat."""
    colour = torch.empty(height * width, 3)
    colour[:] = torch.tensor(cfg.background)
    rows = torch.arange(height * width) // width
    colour *= (1.08 - 0.16 * rows.float() / height)[:, None]
    return colour


def _shade_skin(scene: Scene, face: torch.Tensor, bary: torch.Tensor, light: torch.Tensor):
    """Lambert skin with the hair's shadow and a sky term at the head's pixels.

    Args:
        face, bary: ``(H, W)`` face index and ``(H, W, 3)`` weights of the head.
        light: ``(3,)`` unit direction towards the key light.

    Returns:
        ``head_px (P,)`` flat pixel indices and their ``(P, 3)`` linear RGB.
    """
    cfg = scene.config
    hf = face.reshape(-1)
    head_px = torch.nonzero(hf >= 0).squeeze(1)
    corners = scene.faces[hf[head_px]]  # (P, 3)
    weights = bary.reshape(-1, 3)[head_px]

    def on_head(values: torch.Tensor) -> torch.Tensor:
        return (values[corners] * weights.reshape(-1, 3, *([1] * (values.ndim - 1)))).sum(1)

    normal = torch.nn.functional.normalize(on_head(scene.vertex_normals), dim=1)
    shadow = on_head(scene.head_key_light)
    lam = (normal * light).sum(1).clamp(min=0)
    skin = torch.tensor(cfg.skin_albedo)
    sky_skin = (0.6 + 0.4 * normal[:, 1]) * (0.4 + 0.6 * on_head(scene.head_sky))
    rgb = skin * (cfg.light_intensity * 0.5 * lam * shadow + cfg.ambient * 0.9 * sky_skin)[:, None]
    return head_px, rgb


@dataclass
class _HairSamples:
    """The winning hair sample of each covered pixel: flat pixel ``px (P,)``,
    strand ``si (P,)``, segment ``sj (P,)``, position ``t (P,)`` along it and
    world point ``pos (P, 3)``."""

    px: torch.Tensor
    si: torch.Tensor
    sj: torch.Tensor
    t: torch.Tensor
    pos: torch.Tensor

    def lerp(self, a: torch.Tensor) -> torch.Tensor:
        """Per-point values ``a (N, L, C)`` interpolated at the samples -> ``(P, C)``."""
        si, sj, t = self.si, self.sj, self.t
        return a[si, sj] * (1 - t[:, None]) + a[si, sj + 1] * t[:, None]


def _hair_samples(points: torch.Tensor, winner: torch.Tensor) -> _HairSamples:
    """Decode :func:`splat_polylines`' ``(H, W)`` winners of ``points (N, L, 3)``."""
    length = points.shape[1]
    wf = winner.reshape(-1)
    hair_px = torch.nonzero(wf >= 0).squeeze(1)
    seg = wf[hair_px] // 256
    t = ((wf[hair_px] % 256).float() + 0.5) / 256
    si, sj = seg // (length - 1), seg % (length - 1)
    p0, p1 = points[si, sj], points[si, sj + 1]
    return _HairSamples(hair_px, si, sj, t, p0 + (p1 - p0) * t[:, None])


def _shade_hair(scene: Scene, hs: _HairSamples, centre: torch.Tensor, light: torch.Tensor):
    """``(P, 3)`` linear RGB of the hair samples: Kajiya-Kay with deep-shadow
    transmittance, seen from the camera at ``centre (3,)``."""
    cfg = scene.config
    pos = hs.pos
    tangent = torch.nn.functional.normalize(
        scene.points[hs.si, hs.sj + 1] - scene.points[hs.si, hs.sj], dim=1
    )
    view = torch.nn.functional.normalize(centre - pos, dim=1)
    albedo = hs.lerp(scene.albedo)
    key = hs.lerp(scene.key_light[..., None])[:, 0]
    sky = hs.lerp(scene.sky[..., None])[:, 0]
    tl = (tangent * light).sum(1)
    diffuse = (1 - tl**2).clamp(min=0).sqrt()
    half = torch.nn.functional.normalize(light + view, dim=1)
    # primary lobe shifted towards the tip, secondary towards the root (Marschner-ish R/TRT)
    outward = torch.nn.functional.normalize(pos - pos.mean(0), dim=1)
    t1 = torch.nn.functional.normalize(tangent + 0.12 * outward, dim=1)
    t2 = torch.nn.functional.normalize(tangent - 0.2 * outward, dim=1)
    s1 = (1 - (t1 * half).sum(1) ** 2).clamp(min=0).pow(cfg.shininess / 2)
    s2 = (1 - (t2 * half).sum(1) ** 2).clamp(min=0).pow(cfg.shininess / 6)
    facing = (light * view).sum(1).add(1).mul(0.5).clamp(min=0.2)
    tint = albedo / albedo.amax(1, keepdim=True)
    lit = cfg.light_intensity * key[:, None]
    direct = lit * (
        albedo * diffuse[:, None]
        + cfg.specular * (facing * s1)[:, None]
        + cfg.specular * cfg.secondary * s2[:, None] * tint
    )
    ambient = albedo * (cfg.ambient * (0.25 + 0.75 * sky))[:, None]
    return direct + ambient


def _orientation_votes(hair_uvz: torch.Tensor, hs: _HairSamples, pixels: int) -> torch.Tensor:
    """``(pixels, 3)``: ``(cos 2θ, sin 2θ, 1)`` of the projected tangent at the
    hair pixels, zero elsewhere (averaged over supersamples into orientation
    and coverage)."""
    d = hair_uvz[hs.si, hs.sj + 1, :2] - hair_uvz[hs.si, hs.sj, :2]
    theta2 = 2 * torch.atan2(d[:, 1], d[:, 0])
    vec = torch.zeros(pixels, 3)
    vec[hs.px, 0] = torch.cos(theta2)
    vec[hs.px, 1] = torch.sin(theta2)
    vec[hs.px, 2] = 1.0
    return vec


def _downsample(x: torch.Tensor, height: int, width: int, ss: int) -> torch.Tensor:
    """``(H * W, C)`` -> ``(H / ss, W / ss, C)`` box-filtered."""
    if ss == 1:
        return x.reshape(height, width, -1)
    img = x.reshape(1, height, width, -1).permute(0, 3, 1, 2)
    return torch.nn.functional.avg_pool2d(img, ss)[0].permute(1, 2, 0)


def _head_points(cam: Camera, depth: torch.Tensor, head_px: torch.Tensor, rng) -> np.ndarray:
    """``(Q, 3)`` world points of up to 400 random visible head pixels."""
    if not len(head_px):
        return np.zeros((0, 3))
    W = cam.width
    pick = rng.choice(len(head_px), size=min(400, len(head_px)), replace=False)
    px = head_px[pick]
    u = (px % W).float()
    v = (px // W).float()
    z = depth.reshape(-1)[px]
    Kinv = torch.linalg.inv(torch.as_tensor(cam.K, dtype=torch.float32))
    rays = torch.stack([u, v, torch.ones_like(u)], 1) @ Kinv.T
    cam_pts = rays * z[:, None]
    R = torch.as_tensor(cam.R, dtype=torch.float32)
    tt = torch.as_tensor(cam.t, dtype=torch.float32)
    return ((cam_pts - tt) @ R).numpy().astype(np.float64)


def render_view(scene: Scene, camera: Camera, view_seed: int = 0) -> RenderedView:
    """Render ``scene`` from ``camera`` (pinhole, any size)."""
    if not camera.is_pinhole:
        raise GroomfitError("the renderer draws pinhole cameras only")
    cfg = scene.config
    ss = max(1, int(cfg.supersample))
    cam = camera.scaled(ss) if ss > 1 else camera
    H, W = cam.height, cam.width
    centre = torch.as_tensor(camera.center, dtype=torch.float32)
    light = torch.tensor(cfg.light_dir, dtype=torch.float32)
    light = light / light.norm()

    head_depth, head_face, head_bary = rasterize_triangles(
        _screen(scene.vertices, cam), scene.faces, H, W, cull_backfaces=scene.closed_head
    )
    hair_uvz = _screen(scene.points, cam)
    hs = _hair_samples(scene.points, splat_polylines(hair_uvz, H, W, occluder=head_depth))

    colour = _backdrop(cfg, H, W)
    head_px, skin = _shade_skin(scene, head_face, head_bary, light)
    colour[head_px] = skin
    colour[hs.px] = _shade_hair(scene, hs, centre, light)
    lin = _downsample(colour, H, W, ss)
    acc = _downsample(_orientation_votes(hair_uvz, hs, H * W), H, W, ss)

    rng = np.random.default_rng([cfg.seed, view_seed])
    # sensor noise after the tone curve, as in an 8-bit photo (in linear space it
    # would swamp the shadows)
    noise = torch.from_numpy(rng.normal(0, cfg.noise, size=lin.shape)).float()
    image = ((_srgb(lin) + noise) * 255 + 0.5).clamp(0, 255).to(torch.uint8).numpy()
    coverage = acc[..., 2]
    resultant = torch.sqrt(acc[..., 0] ** 2 + acc[..., 1] ** 2) / coverage.clamp(min=1e-9)
    orient = torch.remainder(0.5 * torch.atan2(acc[..., 1], acc[..., 0]), np.pi)
    orient = torch.where(coverage > 0, orient, torch.full_like(orient, float("nan")))
    conf = (coverage * resultant).clamp(0, 1)

    # samples of the visible surfaces for a sparse SfM-like point cloud
    pos = hs.pos
    pick = rng.choice(len(pos), size=min(400, len(pos)), replace=False) if len(pos) else []
    return RenderedView(
        image=image,
        mask=(coverage >= 0.5).numpy(),
        orient=orient.numpy().astype(np.float32),
        conf=conf.numpy().astype(np.float32),
        hair_points=pos[pick].numpy().astype(np.float64),
        head_points=_head_points(cam, head_depth, head_px, rng),
    )


# ----------------------------------------------------------------------------- captures


def random_similarity(seed: int) -> np.ndarray:
    """A random ``(4, 4)`` similarity: rotation up to 20 deg about a random
    axis, scale 0.7-1.3, translation up to 10 cm per axis."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(-20, 20))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    m = np.eye(4)
    m[:3, :3] = rng.uniform(0.7, 1.3) * R
    m[:3, 3] = rng.uniform(-0.1, 0.1, size=3)
    return m


def render_capture(
    groom: Curves | Path | str,
    out_dir: Path | str,
    config: RenderConfig | None = None,
    *,
    head_mesh=None,
    frame: np.ndarray | None = None,
    sfm_noise: float = 0.001,
    progress: bool = False,
) -> list[Camera]:
    """Render ``groom`` on a head into a capture folder (layout: module doc).

    Args:
        groom: a :class:`Curves` or a groom file (any groomfit format), head frame.
        out_dir: the capture folder (created; existing render outputs are replaced).
        config: render settings.
        head_mesh: a ``trimesh.Trimesh`` in the groom's frame (default: the template head).
        frame: optional ``(4, 4)`` similarity from the head frame to the capture
            frame (SfM frames are arbitrary); identity by default.
        sfm_noise: std (metres, head frame) of the noise on the sparse points.
        progress: show a progress bar.

    Returns:
        the cameras, in the capture frame.
    """
    from prior.formats import read_curves, write_curves

    cfg = config or RenderConfig()
    src_path = None
    if not isinstance(groom, Curves):
        src_path = Path(groom)
        groom = read_curves(src_path)
    if len(groom) == 0:
        raise GroomfitError("the groom has no strands")
    strands = Strands.from_curves(groom).points
    if head_mesh is None:
        from prior.head import template_head

        head_mesh = template_head().mesh
    m = np.eye(4) if frame is None else np.asarray(frame, dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise GroomfitError("frame must be a finite 4x4 matrix")
    scale = float(np.cbrt(np.linalg.det(m[:3, :3])))
    if scale <= 0 or not np.allclose(m[:3, :3] @ m[:3, :3].T, scale**2 * np.eye(3), atol=1e-6):
        raise GroomfitError("frame must be a similarity (rotation x uniform scale + translation)")

    scene = make_scene(strands, head_mesh, cfg)
    cameras = orbit_cameras(
        cfg.views,
        cfg.size,
        target=cfg.target,
        distance=cfg.distance,
        elevations_deg=cfg.elevations_deg,
        fov_deg=cfg.fov_deg,
        seed=cfg.seed,
    )
    out = Path(out_dir)
    ours = ("images", "masks", "sparse", "gt")
    if any((out / sub).exists() for sub in ours) and not (out / "gt" / "render.json").is_file():
        # never overwrite photos: only an earlier render may be replaced
        raise GroomfitError(f"{out} holds a capture that groomfit render did not write; "
                            "choose another output folder")  # fmt: skip
    for sub in ours:
        if (out / sub).exists():
            shutil.rmtree(out / sub)
    (out / "images").mkdir(parents=True)
    (out / "masks").mkdir()
    (out / "gt" / "orient").mkdir(parents=True)

    rng = np.random.default_rng([cfg.seed, 7])
    sparse = []
    for i, cam in enumerate(tqdm(cameras, desc="render", unit="view", disable=not progress)):
        view = render_view(scene, cam, view_seed=i)
        stem = cam.stem
        cv2.imwrite(str(out / "images" / f"{stem}.png"), view.image[..., ::-1])
        cv2.imwrite(str(out / "masks" / f"{stem}.png"), view.mask.astype(np.uint8) * 255)
        np.save(out / "gt" / "orient" / f"{stem}_orient.npy", view.orient)
        np.save(out / "gt" / "orient" / f"{stem}_conf.npy", view.conf)
        sparse += [view.head_points, view.hair_points]
    pts = np.concatenate(sparse) if sparse else np.zeros((0, 3))
    pts = pts + rng.normal(0, sfm_noise, size=pts.shape)
    pts = pts @ m[:3, :3].T + m[:3, 3]
    cams_out = [c.transformed(m) for c in cameras]
    write_colmap(cams_out, out / "sparse" / "0", points=pts)
    if frame is None and src_path is not None:
        shutil.copy2(src_path, out / "gt" / f"groom{''.join(src_path.suffixes)}")
    else:
        moved = Curves(
            groom.points @ m[:3, :3].T + m[:3, 3],
            groom.counts,
            widths=None if groom.widths is None else groom.widths * scale,
            root_uv=groom.root_uv,
            guide=groom.guide,
        )
        write_curves(out / "gt" / "groom.ply", moved, "m")
    (out / "gt" / "head_transform.json").write_text(
        json.dumps({"matrix": m.tolist()}, indent=2) + "\n"
    )
    settings = asdict(cfg)
    settings["groom"] = None if src_path is None else str(src_path)
    settings["strands"] = len(groom)
    (out / "gt" / "render.json").write_text(json.dumps(settings, indent=2) + "\n")
    return cams_out
