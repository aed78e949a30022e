"""Z-buffers in screen space: triangle meshes and polylines, on the CPU in torch.

The one rasteriser of groomfit: the fit's head depth maps
(:func:`recon.project.head_depth`), the report's strand images and head
buffers (:mod:`recon.strand_view`, :mod:`recon.report`) and the synthetic
capture renderer (:mod:`recon.render`) all draw with it.

* :func:`rasterize_triangles` -- a mesh, per pixel centre: nearest depth, face
  and perspective-correct barycentric weights.
* :func:`splat_polylines` -- polylines cut into sub-pixel samples, the nearest
  sample per pixel wins (1-pixel-wide lines that occlude each other and an
  optional occluder depth map).

Inputs are already projected: ``(u, v)`` pixels with centres at integers
(SPEC §2) and depth along the optical axis (:func:`recon.distortion.project`).
Both z-buffers pack a quantised depth and an index into one int64 key and keep
the minimum key per pixel (``scatter_reduce``), so ties resolve the same way on
every run.
"""

from __future__ import annotations

import torch

__all__ = ["rasterize_triangles", "splat_polylines"]


def _quantised(depth: torch.Tensor, near: float, far: float) -> torch.Tensor:
    """The depth part of :func:`_pack`'s keys, as floats (not yet truncated)."""
    return ((depth - near) / (far - near)).clamp(0, 1) * (2**26 - 1)


def _pack(depth: torch.Tensor, index: torch.Tensor, near: float, far: float) -> torch.Tensor:
    """int64 keys whose order is the depth order; the low 36 bits carry ``index``."""
    return (_quantised(depth, near, far).to(torch.int64) << 36) | index


def _unpack_index(key: torch.Tensor) -> torch.Tensor:
    return key & (2**36 - 1)


_EMPTY = torch.iinfo(torch.int64).max


def _barycentric(tri: torch.Tensor, px: torch.Tensor, py: torch.Tensor):
    """Barycentric weights of pixel centres ``(px, py)`` in screen triangles
    ``tri (..., 3, 3)`` (u, v, depth); also the signed double area."""
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    area = (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
        c[..., 0] - a[..., 0]
    )
    safe = torch.where(area.abs() > 1e-12, area, torch.ones_like(area))
    w0 = ((b[..., 0] - px) * (c[..., 1] - py) - (b[..., 1] - py) * (c[..., 0] - px)) / safe
    w1 = ((c[..., 0] - px) * (a[..., 1] - py) - (c[..., 1] - py) * (a[..., 0] - px)) / safe
    return torch.stack([w0, w1, 1 - w0 - w1], dim=-1), area


def rasterize_triangles(
    uvz: torch.Tensor,
    faces: torch.Tensor,
    height: int,
    width: int,
    *,
    cull_backfaces: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Z-buffer a triangle mesh.

    Args:
        uvz: ``(V, 3)`` vertices in pixels (u, v; centres at integers) and depth.
        faces: ``(F, 3)`` int64 vertex indices.
        height, width: image size.
        cull_backfaces: skip triangles facing away (only for closed meshes with
            outward, consistent winding).

    Returns:
        ``depth (H, W)`` (inf where empty), ``face (H, W)`` int64 (-1 where
        empty) and ``bary (H, W, 3)`` perspective-correct barycentric weights of
        the visible face. A pixel is covered when its centre lies in the
        triangle; triangles with a vertex behind the camera are dropped.
    """
    if uvz.ndim != 2 or uvz.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError("uvz must be (V, 3) and faces (F, 3)")
    tri = uvz[faces]  # (F, 3, 3)
    keep = (tri[:, :, 2] > 1e-4).all(1)
    lo = tri[:, :, :2].amin(1).ceil()  # first pixel centre inside the box
    hi = tri[:, :, :2].amax(1).floor()
    lo = torch.maximum(lo, torch.zeros_like(lo))
    hi = torch.minimum(hi, torch.tensor([width - 1.0, height - 1.0], dtype=hi.dtype))
    keep &= (hi >= lo).all(1)
    if cull_backfaces:
        _, area = _barycentric(tri, tri[:, 0, 0], tri[:, 0, 1])
        keep &= area < 0  # outward winding looks clockwise in an image with y down
    fid = torch.nonzero(keep).squeeze(1)
    zbuf = torch.full((height * width,), _EMPTY, dtype=torch.int64)
    depth = torch.full((height * width,), float("inf"), dtype=uvz.dtype)
    bary_out = torch.zeros(height * width, 3, dtype=uvz.dtype)
    if len(fid) == 0:
        face = torch.full((height, width), -1, dtype=torch.int64)
        return depth.reshape(height, width), face, bary_out.reshape(height, width, 3)
    near = float(tri[fid, :, 2].min())
    far = float(tri[fid, :, 2].max()) + 1e-6
    span = (hi[fid] - lo[fid] + 1).to(torch.int64)  # (F', 2) pixels per axis
    count = span[:, 0] * span[:, 1]
    for part in torch.split(torch.arange(len(fid)), 200_000):
        owner = torch.repeat_interleave(part, count[part])
        first = torch.cumsum(count[part], 0) - count[part]
        k = torch.arange(len(owner)) - torch.repeat_interleave(first, count[part])
        sw = span[owner, 0]
        px = lo[fid[owner], 0] + (k % sw).to(uvz.dtype)
        py = lo[fid[owner], 1] + (k // sw).to(uvz.dtype)
        t = tri[fid[owner]]
        w, area = _barycentric(t, px, py)
        inside = (w >= 0).all(1) & (area.abs() > 1e-12)
        # perspective-correct depth: interpolate 1/z
        z = 1.0 / (w / t[..., 2]).sum(1).clamp(min=1e-9)
        cell = (py.long() * width + px.long())[inside]
        zbuf.scatter_reduce_(0, cell, _pack(z[inside], fid[owner][inside], near, far), "amin")
    hit = zbuf != _EMPTY
    face = torch.where(hit, _unpack_index(zbuf), torch.full_like(zbuf, -1))
    # exact depth and weights of the winning face at the pixel centre (keys are quantised)
    cells = torch.nonzero(hit).squeeze(1)
    t = tri[face[cells]]
    w, _ = _barycentric(t, (cells % width).to(uvz.dtype), (cells // width).to(uvz.dtype))
    inv = w / t[..., 2]
    depth[cells] = 1.0 / inv.sum(1)
    bary_out[cells] = inv * depth[cells, None]
    return (
        depth.reshape(height, width),
        face.reshape(height, width),
        bary_out.reshape(height, width, 3),
    )


_OCCLUDER = 2**36 - 1  # the index the occluder's keys carry


def _hidden_by_tiles(lo, hi, tile_far, tile: int, height: int, width: int, near, far):
    """``(S,)`` bool: segments with bounding box ``lo, hi (S, 3)`` that lie behind
    every (full) tile they touch, by the tiles' farthest quantised depth
    ``tile_far (TH, TW)``."""
    # tiles of the pixels the samples round to (rounding can cross a tile edge)
    tx0 = torch.div(lo[:, 0].round().clamp(0, width - 1), tile, rounding_mode="floor")
    tx1 = torch.div(hi[:, 0].round().clamp(0, width - 1), tile, rounding_mode="floor")
    ty0 = torch.div(lo[:, 1].round().clamp(0, height - 1), tile, rounding_mode="floor")
    ty1 = torch.div(hi[:, 1].round().clamp(0, height - 1), tile, rounding_mode="floor")
    tx0, tx1, ty0, ty1 = (x.long() for x in (tx0, tx1, ty0, ty1))
    small = (tx1 - tx0 <= 1) & (ty1 - ty0 <= 1)
    behind = torch.stack(
        [tile_far[ty0, tx0], tile_far[ty0, tx1], tile_far[ty1, tx0], tile_far[ty1, tx1]]
    ).amax(0)
    # the segment's nearest quantised depth, one level of slack for rounding;
    # strictly behind, so ties are still drawn
    zq = _quantised(lo[:, 2], near, far).floor()
    return small & (zq - 1 > behind)


def _segment_samples(pa, pb, index, step: float, height: int, width: int):
    """Samples along segments ``pa -> pb (S, 3)`` at most ``step`` pixels apart.

    Returns the flat pixel of each sample (``height * width`` when outside the
    image), its point ``(P, 3)`` and its identity ``index * 256 + t_quantised``.
    """
    delta = pb - pa
    length = delta[:, :2].abs().amax(1)  # Chebyshev length: no gaps at step <= 1
    count = torch.clamp(torch.ceil(length / step), 1, 4096).to(torch.int64)
    owner = torch.repeat_interleave(torch.arange(len(pa)), count)
    first = torch.cumsum(count, 0) - count
    k = (torch.arange(len(owner)) - first[owner]).to(pa.dtype)
    inv = 1.0 / count.to(pa.dtype)
    t = (k + 0.5) * inv[owner]
    p = torch.addcmul(pa[owner], delta[owner], t[:, None])
    u = torch.round(p[:, 0]).to(torch.int64)
    v = torch.round(p[:, 1]).to(torch.int64)
    cell = v * width + u
    outside = (u < 0) | (u >= width) | (v < 0) | (v >= height)
    cell.masked_fill_(outside, height * width)
    return cell, p, index[owner] * 256 + (t * 255.999).to(torch.int64)


def _tile_far(zbuf: torch.Tensor, height: int, width: int, tile: int) -> torch.Tensor:
    """``(TH, TW)`` farthest quantised depth of each tile of the z-buffer (beyond
    any depth where a pixel is empty)."""
    th, tw = -(-height // tile), -(-width // tile)
    pad_h, pad_w = th * tile - height, tw * tile - width
    depth_q = (zbuf[: height * width] >> 36).to(torch.float32)  # _EMPTY decodes beyond any depth
    depth_q = torch.nn.functional.pad(
        depth_q.reshape(1, height, width), (0, pad_w, 0, pad_h), value=float(2**27)
    )
    return torch.nn.functional.max_pool2d(depth_q[None], tile)[0, 0]


def _occluder_keys(zbuf: torch.Tensor, occluder: torch.Tensor, dtype, near: float, far: float):
    """Write the occluder (0.2 mm nearer than given) into ``zbuf``; returns the
    key range ``(near, far)`` widened to hold it."""
    occ = occluder.reshape(-1).to(dtype) - 2e-4
    has = torch.isfinite(occ)
    if has.any():  # the key's depth range must hold the occluder too
        near = min(near, float(occ[has].min()))
        far = max(far, float(occ[has].max()) + 1e-6)
    zbuf[:-1][has] = _pack(
        occ[has], torch.full_like(occ[has], _OCCLUDER, dtype=torch.int64), near, far
    )
    return near, far


def splat_polylines(
    uvz: torch.Tensor,
    height: int,
    width: int,
    *,
    occluder: torch.Tensor | None = None,
    step: float = 0.8,
    chunk_segments: int = 150_000,
    tile: int = 16,
) -> torch.Tensor:
    """Z-buffer polylines as 1-pixel-wide lines.

    Every segment is cut into samples at most ``step`` pixels apart; each
    sample covers the pixel it falls in; the nearest sample wins.

    Segments are drawn front to back in chunks; after each chunk, tiles of
    ``tile``² pixels that are fully covered remember their farthest depth, and
    later segments lying entirely behind every tile they touch are skipped
    (most of a dense groom is hidden, so this saves most of the work without
    changing the result).

    Args:
        uvz: ``(N, L, 3)`` polyline points in pixels (u, v) and depth.
        occluder: optional ``(H, W)`` depth (inf = empty) that hides samples
            behind it (the head); samples must be 0.2 mm in front of it.

    Returns:
        ``(H, W)`` int64: the winning sample per pixel as
        ``segment_index * 256 + t_quantised`` (segment ``i * (L-1) + j`` of
        polyline ``i``; ``t`` in 0..255 along it), or -1 where empty or where
        the occluder is nearest.
    """
    if uvz.ndim != 3 or uvz.shape[-1] != 3 or uvz.shape[1] < 2:
        raise ValueError(f"uvz must be (N, L >= 2, 3), got {tuple(uvz.shape)}")
    a = uvz[:, :-1].reshape(-1, 3)
    b = uvz[:, 1:].reshape(-1, 3)
    lo = torch.minimum(a, b)
    hi = torch.maximum(a, b)
    valid = (lo[:, 2] > 1e-4) & torch.isfinite(a).all(1) & torch.isfinite(b).all(1)
    valid &= (hi[:, 0] >= -0.5) & (hi[:, 1] >= -0.5) & (lo[:, 0] < width) & (lo[:, 1] < height)
    seg = torch.nonzero(valid).squeeze(1)
    empty = torch.full((height, width), -1, dtype=torch.int64)
    if len(seg) == 0:
        return empty
    near, far = float(lo[seg, 2].min()), float(hi[seg, 2].max()) + 1e-6
    zbuf = torch.full((height * width + 1,), _EMPTY, dtype=torch.int64)  # + 1: off-image samples
    if occluder is not None:
        near, far = _occluder_keys(zbuf, occluder, uvz.dtype, near, far)
    seg = seg[torch.argsort(lo[seg, 2])]  # front to back
    tile_far = None
    for part in torch.split(seg, chunk_segments):
        if tile_far is not None:
            part = part[~_hidden_by_tiles(lo[part], hi[part], tile_far, tile, height, width,
                                          near, far)]  # fmt: skip
            if len(part) == 0:
                continue
        cell, p, ident = _segment_samples(a[part], b[part], part, step, height, width)
        zbuf.scatter_reduce_(0, cell, _pack(p[:, 2], ident, near, far), reduce="amin")
        tile_far = _tile_far(zbuf, height, width, tile)
    index = _unpack_index(zbuf[:-1])
    hair = (zbuf[:-1] != _EMPTY) & (index != _OCCLUDER)
    return torch.where(hair, index, empty.reshape(-1)).reshape(height, width)
