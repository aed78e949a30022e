"""One view of a synthetic capture: z-buffered head and hair, shaded,
supersampled, with ground-truth orientation and sparse surface points."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from kornia.color import linear_rgb_to_rgb

from prior import GroomfitError
from recon.camera import Camera
from recon.distortion import project
from recon.raster import rasterize_triangles, splat_polylines
from recon.render.scene import RenderConfig, Scene

__all__ = ["RenderedView", "render_view"]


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
    # not kornia's unproject_points: it differs by ~5e-8 m, moving the capture's sparse points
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
