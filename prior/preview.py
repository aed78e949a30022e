"""Quick orthographic previews of grooms on the template head.

Not the photographic capture renderer (that is ``recon.render``): this is
for contact sheets and figures. The head is sphere-traced in its SDF; strands
are sampled finely, splatted into a z-buffer (so the head hides what is
behind it) and shaded with a Kajiya-Kay style term along their tangents.
"""

from __future__ import annotations

import numpy as np
import torch

from prior.head import TemplateHead

# view name -> (direction the camera looks along, image-up vector), head frame
VIEWS = {
    "front": ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    "side": ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),  # the subject's left side
    "back": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    "top": ((0.0, -1.0, 0.0), (0.0, 0.0, -1.0)),
}


def _basis(view: str):
    if view not in VIEWS:
        raise ValueError(f"view must be one of {', '.join(VIEWS)}")
    fwd, up = (np.asarray(v, dtype=np.float64) for v in VIEWS[view])
    right = np.cross(fwd, up)
    return fwd, up, right


def _pixel_coords(points: np.ndarray, view: str, size: int, centre, extent: float):
    """Project ``(..., 3)`` to pixel (x, y) and depth along the view direction."""
    fwd, up, right = _basis(view)
    q = np.asarray(points, dtype=np.float64) - np.asarray(centre)
    scale = size / extent
    x = (q @ right) * scale + size / 2
    y = -(q @ up) * scale + size / 2
    return x, y, q @ fwd


def head_depth(head: TemplateHead, view: str, size: int, centre, extent: float):
    """Depth ``(S, S)`` (inf where the ray misses) and normals ``(S, S, 3)`` of the head."""
    fwd, up, right = _basis(view)
    s = (np.arange(size) + 0.5 - size / 2) * extent / size
    gx, gy = np.meshgrid(s, -s)
    origin = np.asarray(centre) + gx[..., None] * right + gy[..., None] * up - 0.5 * fwd
    o = torch.from_numpy(origin.reshape(-1, 3).astype(np.float32))
    d = torch.from_numpy(fwd.astype(np.float32)).expand_as(o)
    t = torch.zeros(len(o))
    for _ in range(48):
        dist = head.sdf(o + t[:, None] * d)
        t = t + dist.clamp(min=-0.01)  # may step back after an overshoot
    p = o + t[:, None] * d
    hit = head.sdf(p).abs() < 2e-3
    normals = torch.nn.functional.normalize(head.sdf.gradient(p), dim=-1)
    depth = np.where(hit.numpy(), (t - 0.5).numpy(), np.inf).reshape(size, size)
    return depth, normals.numpy().reshape(size, size, 3)


def render_groom(
    points: np.ndarray,
    head: TemplateHead,
    view: str = "front",
    size: int = 320,
    extent: float = 0.75,
    centre=(0.0, -0.12, 0.0),
    seed: int = 0,
) -> np.ndarray:
    """An ``(S, S, 3)`` uint8 RGB preview of strands ``(N, L, 3)`` on the head."""
    fwd, _, _ = _basis(view)
    light = np.array([0.4, 0.7, 0.6])
    light /= np.linalg.norm(light)
    img = np.full((size, size, 3), 245, dtype=np.float64)
    hd, hn = head_depth(head, view, size, centre, extent)
    skin = np.array([224.0, 182.0, 156.0])
    lam = np.clip((hn * light).sum(-1), 0.0, 1.0)[..., None]
    head_px = np.isfinite(hd)
    img[head_px] = (skin * (0.45 + 0.55 * lam))[head_px]

    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        return img.astype(np.uint8)
    n, length, _ = pts.shape
    px_len = np.linalg.norm(np.diff(pts, axis=1), axis=-1).max() * size / extent
    sub = int(np.clip(np.ceil(px_len * 1.5), 1, 12))
    w = (np.arange(sub) / sub)[None, None, :, None]
    seg = pts[:, :-1, None] * (1 - w) + pts[:, 1:, None] * w  # (N, L-1, sub, 3)
    tan = pts[:, 1:] - pts[:, :-1]
    tan /= np.maximum(np.linalg.norm(tan, axis=-1, keepdims=True), 1e-12)
    tan = np.broadcast_to(tan[:, :, None], seg.shape)
    frac = np.broadcast_to(np.linspace(0, 1, length - 1)[None, :, None], seg.shape[:3])
    rng = np.random.default_rng(seed)
    base = np.array([92.0, 60.0, 38.0]) * rng.uniform(0.75, 1.25, size=(n, 1, 1, 1))
    base = np.broadcast_to(base, seg.shape)

    flat = seg.reshape(-1, 3)
    x, y, z = _pixel_coords(flat, view, size, centre, extent)
    xi, yi = np.round(x).astype(np.int64), np.round(y).astype(np.int64)
    ok = (xi >= 0) & (xi < size) & (yi >= 0) & (yi < size)
    xi, yi, z = xi[ok], yi[ok], z[ok]
    visible = z < hd[yi, xi] + 1e-3
    xi, yi, z = xi[visible], yi[visible], z[visible]
    pix = yi * size + xi
    order = np.lexsort((z, pix))  # nearest sample first within each pixel
    pix, first = np.unique(pix[order], return_index=True)
    pick = np.nonzero(ok)[0][visible][order[first]]

    t = tan.reshape(-1, 3)[pick]
    tl = (t * light).sum(-1)
    diffuse = np.sqrt(np.clip(1 - tl**2, 0, 1))
    tv = (t * -fwd).sum(-1)
    spec = (
        np.clip(tl * tv + np.sqrt(np.clip(1 - tl**2, 0, 1) * np.clip(1 - tv**2, 0, 1)), 0, 1) ** 40
    )
    depth_shade = np.clip(1.0 - 4.0 * (z[order[first]] - z.min()) * 0.5, 0.55, 1.0)
    colour = base.reshape(-1, 3)[pick] * (0.35 + 0.75 * diffuse)[:, None] * depth_shade[:, None]
    colour = colour + 120.0 * spec[:, None] * (0.6 + 0.4 * frac.reshape(-1)[pick])[:, None]
    out = img.reshape(-1, 3)
    out[pix] = np.clip(colour, 0, 255)
    return out.reshape(size, size, 3).astype(np.uint8)
