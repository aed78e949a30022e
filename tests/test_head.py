import json

import numpy as np
import pytest
import torch
import trimesh

from apps.cli import main
from prior.head import DENSE_RES, GUIDE_RES, HeadShape, TemplateHead, texel_uv
from prior.sdf import SDFGrid, closest_point_on_triangles


def test_mesh_is_watertight_with_adult_proportions(head):
    mesh = head.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    m = head.measurements()
    assert m["breadth_m"] == pytest.approx(0.155, rel=0.2)
    assert m["length_m"] == pytest.approx(0.195, rel=0.2)
    assert m["vertex_to_chin_m"] == pytest.approx(0.23, rel=0.2)
    # origin between the ears: the ears are the widest points near y = 0
    v = mesh.vertices
    widest = v[np.argmax(np.abs(v[:, 0]))]
    assert abs(widest[1]) < 0.03 and abs(widest[2]) < 0.03
    # face towards +z: the nose tip is the frontmost point
    front = v[np.argmax(v[:, 2])]
    assert abs(front[0]) < 0.005 and -0.05 < front[1] < 0.03


def test_scalp_texel_counts(head):
    assert 250 <= head.scalp(GUIDE_RES).num_roots <= 400
    assert 20_000 <= head.scalp(DENSE_RES).num_roots <= 30_000


@pytest.mark.parametrize("res", [GUIDE_RES, DENSE_RES])
def test_scalp_is_left_right_symmetric(head, res):
    s = head.scalp(res)
    np.testing.assert_array_equal(s.mask, s.mask[:, ::-1])
    mirrored = s.positions[:, ::-1] * np.array([-1.0, 1.0, 1.0], dtype=np.float32)
    np.testing.assert_allclose(s.positions[s.mask], mirrored[s.mask], atol=1e-6)


def test_scalp_roots_lie_on_the_head_with_outward_normals(head):
    pos, nrm, uv = head.scalp(GUIDE_RES).roots()
    d = head.sdf(torch.from_numpy(pos)).numpy()
    assert np.abs(d).max() < 5e-4
    assert np.linalg.norm(nrm, axis=1) == pytest.approx(1.0, abs=1e-5)
    # normals point away from the head: stepping along them leaves the head
    assert (head.sdf(torch.from_numpy(pos + 0.005 * nrm)).numpy() > 0.004).mean() > 0.99
    # hair grows on top and at the back, not on the face
    assert pos[:, 1].min() > -0.08 and (pos[pos[:, 2] > 0.06, 1] > 0.08).all()
    # rows run from the forehead to the nape
    s = head.scalp(GUIDE_RES)
    rows = np.nonzero(s.mask)[0]
    z = s.positions[s.mask][:, 2]
    assert np.corrcoef(rows, z)[0, 1] < -0.8
    np.testing.assert_allclose(uv, texel_uv(GUIDE_RES)[s.mask])


def test_scalp_points_for_arbitrary_uv(head):
    s = head.scalp(GUIDE_RES)
    pos, nrm, on = head.scalp_points(s.uv)
    np.testing.assert_array_equal(on, s.mask)
    np.testing.assert_allclose(pos[on], s.positions[on], atol=1e-6)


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


def test_cache_round_trip_is_identical(tmp_path, monkeypatch):
    monkeypatch.setenv("GROOMFIT_CACHE_DIR", str(tmp_path))
    shape = HeadShape(mesh_subdivisions=3, sdf_spacing=0.01)
    built = TemplateHead(shape)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    loaded = TemplateHead(shape)
    np.testing.assert_array_equal(built.mesh.vertices, loaded.mesh.vertices)
    np.testing.assert_array_equal(built.sdf.values.numpy(), loaded.sdf.values.numpy())
    # a damaged cache is rebuilt, not fatal
    next(tmp_path.glob("*.npz")).write_bytes(b"garbage")
    again = TemplateHead(shape)
    np.testing.assert_array_equal(again.mesh.vertices, built.mesh.vertices)


def test_cli_head_writes_watertight_obj_and_scalp(tmp_path, capsys):
    out = tmp_path / "head.obj"
    assert main(["head", "-o", str(out), "--scalp", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    mesh = trimesh.load(out, process=True, force="mesh")
    assert mesh.is_watertight
    assert 250 <= summary["scalp_texels_24x32"] <= 400
    from prior.formats.ply import read_elements

    els, comments = read_elements(tmp_path / "head_scalp_24x32.ply")
    assert len(els["vertex"]) == summary["scalp_texels_24x32"]
    assert "groomfit units=m" in comments
    assert (tmp_path / "head_scalp_216x288.ply").exists()


def test_cli_head_units_cm(tmp_path):
    out = tmp_path / "head_cm.ply"
    assert main(["head", "-o", str(out), "--units", "cm"]) == 0
    mesh = trimesh.load(out, force="mesh")
    assert 14 < np.ptp(mesh.vertices[:, 0]) < 20


def test_cli_head_bad_extension(tmp_path, capsys):
    assert main(["head", "-o", str(tmp_path / "head.xyz")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown mesh extension" in err


def test_sdf_fast_path_matches_reference(head):
    g = torch.Generator().manual_seed(0)
    p = (torch.rand(20000, 3, generator=g) - 0.5) * 0.8  # inside and outside the grid box
    torch.testing.assert_close(head.sdf(p), head.sdf.reference(p), atol=1e-6, rtol=0)
    q = p[:50].double().requires_grad_(True)
    ga = torch.autograd.grad(head.sdf(q).sum(), q)[0]
    gb = torch.autograd.grad(head.sdf.reference(q).sum(), q)[0]
    torch.testing.assert_close(ga, gb, atol=1e-6, rtol=1e-5)
