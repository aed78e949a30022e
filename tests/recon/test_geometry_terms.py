"""recon.geometry.photo and recon.geometry.field: photo-consistency along rays,
and the 3D loss terms of the fit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from recon.camera import orbit_cameras
from recon.geometry import HairGeometry
from recon.geometry.field import GeometryTerms
from recon.geometry.photo import (
    PhotoView,
    ncc,
    neighbours,
    patch_offsets,
    photo_scores,
    photo_scores_reference,
)
from recon.geometry.volume import Volume


def _texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A fixed random-looking texture of the plane (metres -> [0, 1])."""
    rng = np.random.default_rng(3)
    out = np.zeros_like(x)
    for _ in range(12):
        k = rng.normal(0, 400, 2)
        out += np.sin(k[0] * x + k[1] * y + rng.uniform(0, 6.3))
    return 0.5 + out / 12


def _plane_image(cam, z0: float) -> np.ndarray:
    """``(H, W, 3)`` uint8 photo of the textured plane ``z = z0`` (world)."""
    v, u = np.mgrid[: cam.height, : cam.width].astype(np.float64)
    ray = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(cam.K).T @ cam.R
    t = (z0 - cam.center[2]) / ray[..., 2]
    p = cam.center + t[..., None] * ray
    g = np.clip(_texture(p[..., 0], p[..., 1]), 0, 1)
    return np.repeat((g * 255).astype(np.uint8)[..., None], 3, -1)


def test_photo_score_peaks_at_the_true_depth():
    # cameras in front of a textured plane through the orbit's target
    ring = orbit_cameras(40, 96, target=(0.0, 0.0, 0.0), elevations_deg=(-15.0, 0.0, 15.0))
    cams = [c for c in ring if c.center[2] > 0.6]
    assert len(cams) >= 4
    views = [PhotoView.build(c, _plane_image(c, 0.0)) for c in cams]
    near = neighbours(cams, 0, 3, 80.0)
    assert len(near) == 3 and 0 not in near
    src = cams[0]
    rng = np.random.default_rng(0)
    uv = torch.tensor(rng.uniform(30, 66, (40, 2)), dtype=torch.float32)
    ray = np.concatenate([uv.numpy(), np.ones((40, 1))], 1) @ np.linalg.inv(src.K).T @ src.R
    true = (0.0 - src.center[2]) / ray[:, 2]  # the plane's depth (camera z) per pixel
    steps = torch.arange(-8, 9) * 0.004  # a pixel is ~4 mm on the plane
    depths = torch.tensor(true, dtype=torch.float32)[:, None] + steps[None]
    seen = torch.ones(40, len(steps), len(near), dtype=torch.bool)
    score = photo_scores(views[0], uv, depths, [views[j] for j in near], seen, radius=3)
    best = score.argmax(1)
    # within one step everywhere (the patches are fronto-parallel, the plane is not)
    assert int((best - 8).abs().max()) <= 1 and float((best == 8).float().mean()) > 0.6
    assert float(score[:, 8].mean()) > 0.8 > float(score[:, 0].mean())
    # a hypothesis no neighbour sees scores -1
    none = photo_scores(views[0], uv, depths, [views[j] for j in near], seen & False, radius=1)
    assert bool((none == -1).all())


def test_photo_scores_match_the_reference():
    # the fast path against the plain one: neighbours of two image sizes,
    # hypotheses some views do not see, patches partly off the image
    ring = orbit_cameras(40, 96, target=(0.0, 0.0, 0.0), elevations_deg=(-15.0, 0.0, 15.0))
    cams = [c for c in ring if c.center[2] > 0.6]
    small = orbit_cameras(40, 64, target=(0.0, 0.0, 0.0), elevations_deg=(-15.0, 0.0, 15.0))
    small = [c for c in small if c.center[2] > 0.6]
    views = [PhotoView.build(c, _plane_image(c, 0.0)) for c in cams[:2]]
    views += [PhotoView.build(c, _plane_image(c, 0.01)) for c in small[2:4]]
    gen = torch.Generator().manual_seed(0)
    uv = torch.rand(50, 2, generator=gen) * 100 - 2
    depths = 0.3 + torch.rand(50, 9, generator=gen) * 0.4
    seen = torch.rand(50, 9, 3, generator=gen) > 0.3
    for radius in (1, 3):
        fast = photo_scores(views[0], uv, depths, views[1:], seen, radius)
        slow = photo_scores_reference(views[0], uv, depths, views[1:], seen, radius)
        assert torch.allclose(fast, slow, atol=2e-4), float((fast - slow).abs().max())
        assert bool(((fast == -1) == ~seen.any(-1)).all())


def test_photo_scores_reject_bad_shapes():
    ring = orbit_cameras(4, 32, target=(0.0, 0.0, 0.0))
    views = [PhotoView.build(c, _plane_image(c, 0.0)) for c in ring[:2]]
    uv, depths = torch.zeros(5, 2), torch.ones(5, 3)
    with pytest.raises(ValueError, match="seen must be"):
        photo_scores(views[0], uv, depths, views[1:], torch.ones(5, 3, 2, dtype=torch.bool), 1)
    with pytest.raises(ValueError, match="uv must be"):
        photo_scores(views[0], uv[:4], depths, views[1:], torch.ones(5, 3, 1, dtype=torch.bool), 1)


def test_ncc_and_patch():
    a = torch.tensor([[1.0, 2.0, 3.0, 5.0]])
    assert torch.allclose(ncc(a, 2 * a + 1), torch.ones(1))
    assert torch.allclose(ncc(a, -a), -torch.ones(1))
    assert float(ncc(a, torch.ones(1, 4))) == 0.0  # a flat patch
    o = patch_offsets(2)
    assert o.shape == (25, 2) and bool((o[0] == 0).all())


def _geometry(points, tangents, occupied, origin, voxel):
    n = len(points)
    return HairGeometry(
        np.asarray(points, np.float32), np.asarray(tangents, np.float32),
        np.ones(n, np.float32), np.full(n, 3), np.ones(n, np.float32),
        Volume(occupied, np.asarray(origin, np.float64), voxel),
    )  # fmt: skip


def _line_geometry():
    """A line field along x at y = z = 0 (1 mm apart) and a slab volume around it."""
    xs = np.arange(-0.03, 0.0301, 0.001)
    pts = np.stack([xs, 0 * xs, 0 * xs], 1)
    tan = np.tile([1.0, 0.0, 0.0], (len(xs), 1))
    occ = np.zeros((40, 11, 11), dtype=bool)
    occ[5:35, 3:8, 3:8] = True  # x in [-0.03, 0.03), |y|, |z| <= 4 mm
    return _geometry(pts, tan, occ, (-0.039, -0.010, -0.010), 0.002)


def test_line_term_explains_each_line_point_by_its_nearest_strand():
    terms = GeometryTerms(_line_geometry(), sigma=0.002)
    xs = torch.arange(-0.03, 0.0301, 0.0005)
    strand = torch.stack([xs, 0 * xs, 0 * xs], 1)
    along = torch.tensor([[1.0, 0.0, 0.0]]).expand_as(strand)
    assert float(terms.line(strand, along)) < 1e-6
    # 3 mm off (sliding along the line costs nothing): the Cauchy kernel of 3 mm
    off = strand + torch.tensor([0.0, 0.003, 0.0])
    assert abs(float(terms.line(off, along)) - np.log1p(0.003**2 / 0.002**2)) < 1e-5
    # on the line but across it: the bounded angle term, 1 / 1.1
    across = torch.tensor([[0.0, 1.0, 0.0]]).expand_as(strand)
    assert abs(float(terms.line(strand, across)) - 1 / 1.1) < 1e-4
    # only the nearest strand answers: a second strand 5 mm away feels nothing,
    # and the gradient pulls the answering one onto the line
    both = torch.cat([off, strand + torch.tensor([0.0, 0.008, 0.0])]).requires_grad_(True)
    terms.line(both, torch.cat([along, along])).backward()
    g = both.grad
    assert float(g[len(off) :].abs().max()) == 0.0
    assert float(g[: len(off), 1].min()) >= 0 and float(g[: len(off), 1].sum()) > 0


def test_geometry_terms_gradcheck():
    terms = GeometryTerms(_line_geometry(), sigma=0.002)
    x = torch.tensor([[0.0104, 0.0021, -0.0013], [-0.0052, -0.0017, 0.0009]],
                     dtype=torch.float64, requires_grad=True)  # fmt: skip
    d = torch.nn.functional.normalize(torch.tensor([[1.0, 0.2, 0.1], [0.9, -0.3, 0.2]],
                                                   dtype=torch.float64), dim=1)  # fmt: skip
    d.requires_grad_()
    assert torch.autograd.gradcheck(lambda e: terms.line(x.detach(), e), (d,))
    # in the points, with directions along the line (the angle's proximity
    # weight is held fixed by design: a bad angle must not push a point away)
    along = torch.tensor([[1.0, 0.0, 0.0]] * 2, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda p: terms.line(p, along), (x,))
    far = torch.tensor([[0.0104, 0.0151, -0.0013]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(terms.outside, (far,))


def test_volume_term_is_zero_inside_and_huber_outside():
    terms = GeometryTerms(_line_geometry(), sigma=0.002)
    inside = torch.tensor([[0.0, 0.0, 0.0], [0.02, 0.002, -0.002]])
    assert float(terms.outside(inside)) == 0.0
    # 1 cm above the slab's top voxel centre (y = 4 mm), and far beyond the grid
    # Huber with delta = 2 mm: 2 * (10 - 1) = 18 for 10 mm
    above = float(terms.outside(torch.tensor([[0.0, 0.014, 0.0]])))
    assert abs(above - 18.0) < 0.2
    near = float(terms.outside(torch.tensor([[0.0, 0.005, 0.0]])))
    assert abs(near - 0.5) < 0.05  # 1 mm: 0.5 * 1²
    beyond = float(terms.outside(torch.tensor([[0.0, 0.5, 0.0]])))
    assert abs(beyond - 2 * (496 - 1)) < 4  # the grid border is within a voxel


def test_a_view_without_neighbours_finds_no_photo_points():
    from recon.geometry.lines import LineViews, RaySearch, line_points
    from recon.geometry.volume import ViewData

    cam = orbit_cameras(1, 32, target=(0.0, 0.0, 0.0))[0]
    mask = np.ones((32, 32), dtype=bool)
    view = LineViews.build(ViewData.build(cam, mask, np.full((32, 32), np.inf)),
                           np.zeros((32, 32)), np.ones((32, 32)), np.full((32, 32), 0.7))  # fmt: skip
    search = RaySearch(stride=4, offsets=np.array([0.0, 0.001]), max_angle_deg=10.0,
                       min_views=2, min_conf=0.3, neighbours=())  # fmt: skip
    photo = PhotoView.build(cam, np.zeros((32, 32, 3), np.uint8))
    points, tangents, conf, inliers, score = line_points(0, [view], search, [photo])
    assert points.shape == (0, 3) and len(score) == 0
