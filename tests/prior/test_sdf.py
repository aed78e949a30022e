"""prior.sdf: the template head's signed distance field against trimesh, outside
its grid, gradients, the fast path against the reference; closest points on
triangles against brute force."""

import numpy as np
import torch
import trimesh

from prior.sdf import SDFGrid, closest_point_on_triangles


def test_sdf_sign_and_distance_match_trimesh(head):
    rng = np.random.default_rng(0)
    mesh = head.mesh
    # 1000 random points near the head: surface samples pushed in or out by up to 2 cm
    surf, face = trimesh.sample.sample_surface(mesh, 1000, seed=1)
    pts = surf + mesh.face_normals[face] * rng.uniform(-0.02, 0.02, size=(1000, 1))
    sdf = head.sdf(torch.from_numpy(pts)).double().numpy()
    inside = mesh.contains(pts)
    assert ((sdf < 0) == inside).mean() >= 0.995
    _, exact, _ = trimesh.proximity.closest_point(mesh, pts)
    near = exact < 0.01
    assert near.sum() > 400
    err = np.abs(np.abs(sdf[near]) - exact[near])
    assert err.max() < 1e-3, f"max |error| {err.max() * 1000:.2f} mm within 1 cm"


def test_sdf_outside_the_grid_grows_with_distance(head):
    far = torch.tensor([[0.0, 2.0, 0.0], [3.0, 0.0, 0.0]])
    d = head.sdf(far)
    assert (d > 1.5).all()


def test_sdf_gradcheck_and_gradient_direction():
    # a sphere of radius 0.5 sampled on a coarse grid
    axis = torch.linspace(-1, 1, 21, dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1)
    sdf = SDFGrid(grid.norm(dim=-1) - 0.5, torch.full((3,), -1.0), 0.1)
    sdf.values = sdf.values.double()
    sdf.origin = sdf.origin.double()
    p = torch.rand(8, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) - 0.5
    p = p.requires_grad_(True)
    assert torch.autograd.gradcheck(sdf, (p,), eps=1e-7, atol=1e-6)
    q = torch.tensor([[0.63, 0.0, 0.0], [0.0, -0.71, 0.0]], dtype=torch.float64)
    g = sdf.gradient(q)
    assert g[0, 0] > 0.9 and g[1, 1] < -0.9
    torch.testing.assert_close(sdf(q), q.norm(dim=-1) - 0.5, atol=0.01, rtol=0)


def test_closest_point_on_triangles_against_brute_force():
    rng = np.random.default_rng(3)
    a, b, c = (rng.normal(size=(200, 3)) for _ in range(3))
    p = rng.normal(size=(200, 3)) * 2
    q = closest_point_on_triangles(p, a, b, c)
    # brute force: dense barycentric sampling of each triangle
    s = np.linspace(0, 1, 201)
    u, v = np.meshgrid(s, s)
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    for i in range(0, 200, 20):
        samples = a[i] + u[:, None] * (b[i] - a[i]) + v[:, None] * (c[i] - a[i])
        brute = np.linalg.norm(samples - p[i], axis=1).min()
        assert np.linalg.norm(q[i] - p[i]) <= brute + 1e-12
        assert np.linalg.norm(q[i] - p[i]) >= brute - 0.02


def test_sdf_fast_path_matches_reference(head):
    g = torch.Generator().manual_seed(0)
    p = (torch.rand(20000, 3, generator=g) - 0.5) * 0.8  # inside and outside the grid box
    torch.testing.assert_close(head.sdf(p), head.sdf.reference(p), atol=1e-6, rtol=0)
    q = p[:50].double().requires_grad_(True)
    ga = torch.autograd.grad(head.sdf(q).sum(), q)[0]
    gb = torch.autograd.grad(head.sdf.reference(q).sum(), q)[0]
    torch.testing.assert_close(ga, gb, atol=1e-6, rtol=1e-5)
