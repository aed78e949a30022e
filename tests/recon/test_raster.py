"""The z-buffers: the triangle rasteriser against brute force, the polyline
splatter's culling, gap-free lines and nearest-wins."""

import numpy as np
import torch
import trimesh

from recon.raster import rasterize_triangles, splat_polylines
from tests.recon.views_scene import front_camera, pinhole_project


def test_rasterizer_matches_brute_force():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    cam = front_camera(40, eye=(0.1, 0.2, 0.5))
    uvz = pinhole_project(mesh.vertices, cam)
    for cull in (False, True):
        depth, face, bary = rasterize_triangles(
            torch.from_numpy(uvz), torch.from_numpy(mesh.faces), 40, 40, cull_backfaces=cull
        )
        # brute force: every pixel against every triangle, perspective-correct depth
        yy, xx = np.mgrid[0:40, 0:40]
        px = np.stack([xx.ravel(), yy.ravel()], 1).astype(float)
        tri = uvz[mesh.faces]  # (F, 3, 3)
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])

        def edge(p, q, px=px):
            return ((p[None, :, 0] - px[:, None, 0]) * (q[None, :, 1] - px[:, None, 1])
                    - (p[None, :, 1] - px[:, None, 1]) * (q[None, :, 0] - px[:, None, 0]))  # fmt: skip

        w0, w1 = edge(b, c) / area, edge(c, a) / area
        w2 = 1 - w0 - w1
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        z = 1 / (w0 / a[:, 2] + w1 / b[:, 2] + w2 / c[:, 2])
        ref = np.where(inside, z, np.inf).min(1).reshape(40, 40)
        np.testing.assert_allclose(depth.numpy(), ref, atol=1e-9)
        hit = np.isfinite(ref)
        assert (face.numpy() >= 0).sum() == hit.sum()
        # the weights reproduce the pixel's 3D point on the sphere
        f = face.numpy()[hit]
        p = (mesh.vertices[mesh.faces[f]] * bary.numpy()[hit][:, :, None]).sum(1)
        assert np.abs(np.linalg.norm(p, axis=1) - 0.1).max() < 3e-3  # flat facets


def test_splatter_front_to_back_culling_changes_nothing():
    rng = np.random.default_rng(0)
    pts = np.cumsum(rng.normal(0, 3.0, size=(300, 30, 3)), axis=1)
    pts[..., :2] += rng.uniform(0, 96, size=(300, 1, 2))
    pts[..., 2] = np.abs(pts[..., 2]) + rng.uniform(1, 5, size=(300, 1))
    uvz = torch.from_numpy(pts)
    occ = torch.full((96, 96), float("inf"), dtype=torch.float64)
    occ[30:60, 30:60] = 3.0
    full = splat_polylines(uvz, 96, 96, occluder=occ, chunk_segments=10**9)
    for chunk, tile in ((100, 16), (500, 8), (37, 4)):
        culled = splat_polylines(uvz, 96, 96, occluder=occ, chunk_segments=chunk, tile=tile)
        assert torch.equal(full, culled)
    assert (full >= 0).float().mean() > 0.3


def test_splatter_draws_gapless_lines_and_keeps_the_nearest():
    # a long diagonal near line over a horizontal far one
    uvz = torch.tensor(
        [[[2.0, 2.0, 1.0], [40.0, 30.0, 1.0]], [[0.0, 16.0, 2.0], [47.0, 16.0, 2.0]]],
        dtype=torch.float64,
    )
    win = splat_polylines(uvz, 48, 48)
    cells = torch.nonzero(win >= 0)
    seg = win[win >= 0] // 256
    # the horizontal far line covers row 16 except where the diagonal crosses it
    row = win[16]
    assert (row >= 0).all()
    crossing = int(np.round(2 + (16 - 2) * 38 / 28))
    assert row[crossing] // 256 == 0 and (row[:10] // 256 == 1).all()
    # the diagonal is 8-connected: every column from 2 to 40 has a pixel
    diag_cols = {int(x) for (y, x), s in zip(cells.tolist(), seg.tolist(), strict=True) if s == 0}
    assert set(range(2, 41)) <= diag_cols
    # an occluder in front hides everything
    occ = torch.full((48, 48), 0.5, dtype=torch.float64)
    assert (splat_polylines(uvz, 48, 48, occluder=occ) == -1).all()
