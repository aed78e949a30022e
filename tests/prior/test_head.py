"""prior.head: the template head mesh, the scalp maps and their symmetry, the cache."""

import numpy as np
import pytest
import torch

from prior.head import DENSE_RES, GUIDE_RES, HeadShape, TemplateHead, texel_uv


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
