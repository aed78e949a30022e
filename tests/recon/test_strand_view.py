"""Strands seen from a camera: projection against a hand computation, head
occlusion, the strands' orientation image (convention, z-buffer)."""

import numpy as np
import pytest
import trimesh

from recon.strand_view import ProjectedStrands, project_strands, strand_orientation_image
from tests.recon.views_scene import camera, identity_camera, line


def test_project_matches_hand_computation():
    cam = camera(size=64, f=80.0)  # at z = 1 looking down -z: x_cam = X, y_cam = -Y, z = 1 - Z
    pts = np.array(
        [
            [[0.0, 0.0, 0.0], [0.1, 0.05, 0.0], [0.1, 0.05, 0.5], [-0.2, -0.1, 0.2]],
            [[0.0, 0.0, 2.0], [0.0, 0.0, 1.5], [1.0, 0.0, 0.0], [0.0, -0.45, 0.0]],
        ]
    )
    proj = project_strands(pts, cam)
    X, Y, Z = pts[..., 0], pts[..., 1], pts[..., 2]
    z = 1 - Z
    u = 80 * X / z + 31.5
    v = 80 * -Y / z + 31.5
    front = z > 0
    np.testing.assert_allclose(proj.depth, z, atol=1e-6)
    np.testing.assert_allclose(proj.uv[..., 0][front], u[front], atol=1e-3)
    np.testing.assert_allclose(proj.uv[..., 1][front], v[front], atol=1e-3)
    assert proj.uv.shape == (2, 4, 2) and proj.visible.dtype == bool
    # behind the camera (z = -1, -0.5), outside the image (u = 111.5, v = 67.5): hidden
    expected = np.array([[True, True, True, True], [False, False, False, False]])
    np.testing.assert_array_equal(proj.visible, expected)


def test_project_uses_lens_distortion():
    k = 0.3
    cam = camera(size=64, f=80.0, model="SIMPLE_RADIAL", dist=(k,))
    pts = np.array([[[0.2, 0.1, 0.0], [-0.1, 0.25, 0.2]]])
    proj = project_strands(pts, cam)
    x, y, z = pts[0, :, 0], -pts[0, :, 1], 1 - pts[0, :, 2]
    xn, yn = x / z, y / z
    r2 = xn**2 + yn**2
    np.testing.assert_allclose(proj.uv[0, :, 0], 80 * xn * (1 + k * r2) + 31.5, atol=1e-3)
    np.testing.assert_allclose(proj.uv[0, :, 1], 80 * yn * (1 + k * r2) + 31.5, atol=1e-3)


def test_head_hides_strands_behind_it():
    head = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    cam = camera(size=64, f=80.0)
    strands = np.stack(
        [
            line((-0.05, 0.0, -0.3), (0.05, 0.0, -0.3)),  # behind the head
            line((-0.05, 0.0, 0.2), (0.05, 0.0, 0.2)),  # in front of it
            line((0.3, -0.05, -0.3), (0.3, 0.05, -0.3)),  # behind, but beside it
            line((0.0, 0.0, 0.1), (0.0, 0.0, 0.25)),  # root on the surface, facing the camera
        ]
    )
    proj = project_strands(strands, cam, head_mesh=head)
    assert not proj.visible[0].any()
    assert proj.visible[1].all()
    assert proj.visible[2].all()
    assert proj.visible[3].all()
    # without the head everything is visible
    assert project_strands(strands, cam).visible.all()
    # a strand that passes behind the head's silhouette is cut there
    cross = line((-0.4, 0.0, -0.3), (0.4, 0.0, -0.3))[None]
    vis = project_strands(cross, cam, head_mesh=head).visible[0]
    assert vis[:20].all() and vis[-20:].all() and not vis[45:55].any()


def test_bad_strand_shapes_raise():
    cam = camera()
    for bad in (np.zeros((10, 3)), np.zeros((2, 5, 2)), np.zeros((2, 1, 3))):
        with pytest.raises(ValueError):
            project_strands(bad, cam)
    with pytest.raises(ValueError):
        ProjectedStrands(np.zeros((2, 5, 2)), np.zeros((2, 4)), np.zeros((2, 5), bool))


# ----------------------------------------------------------------------------- orientation image


def _orient(strands, cam):
    proj = project_strands(np.asarray(strands), cam)
    return strand_orientation_image(proj, cam.height, cam.width)


def test_orientation_image_follows_the_spec_convention():
    cam = identity_camera()  # f = 50, z = 1: 0.01 m = 0.5 px
    cases = {
        "horizontal": (line((-0.3, 0.0, 1.0), (0.3, 0.0, 1.0)), 0.0),
        "vertical": (line((0.0, -0.3, 1.0), (0.0, 0.3, 1.0)), np.pi / 2),
        "down-right": (line((-0.2, -0.2, 1.0), (0.2, 0.2, 1.0)), np.pi / 4),
        "up-right": (line((-0.2, 0.2, 1.0), (0.2, -0.2, 1.0)), 3 * np.pi / 4),
        "right-to-left": (line((0.3, 0.1, 1.0), (-0.3, 0.1, 1.0)), 0.0),  # undirected
    }
    for name, (strand, expected) in cases.items():
        theta, cov = _orient(strand[None], cam)
        assert cov.any(), name
        assert np.isfinite(theta[cov]).all() and np.isnan(theta[~cov]).all(), name
        assert ((theta[cov] >= 0) & (theta[cov] < np.pi)).all(), name
        d = np.remainder(theta[cov] - expected, np.pi)
        err = np.degrees(np.minimum(d, np.pi - d))
        assert err.max() < 0.5, (name, err.max())
    # a 1-px line: the horizontal strand spans u = 32 +- 15 px on row 24
    theta, cov = _orient(cases["horizontal"][0][None], cam)
    rows = np.flatnonzero(cov.any(1))
    assert rows.tolist() == [24] and 30 <= cov.sum() <= 32


def test_orientation_image_near_strand_wins():
    cam = identity_camera()
    horizontal = line((-0.3, 0.0, 1.0), (0.3, 0.0, 1.0))
    vertical = line((0.0, -0.3, 1.0), (0.0, 0.3, 1.0))
    for near, expected in (("horizontal", 0.0), ("vertical", np.pi / 2)):
        h = horizontal * (0.5 if near == "horizontal" else 1.0)  # same image line, nearer
        v = vertical * (0.5 if near == "vertical" else 1.0)
        for strands in (np.stack([h, v]), np.stack([v, h])):  # order does not matter
            theta, cov = _orient(strands, cam)
            assert cov[24, 32] and cov[24, 20] and cov[12, 32]  # the crossing, each strand
            assert theta[24, 32] == pytest.approx(expected, abs=1e-3), near
            assert theta[24, 20] == pytest.approx(0.0, abs=1e-3)
            assert theta[12, 32] == pytest.approx(np.pi / 2, abs=1e-3)


def test_orientation_image_skips_hidden_points():
    cam = identity_camera()
    strand = line((-0.3, 0.0, 1.0), (0.3, 0.0, 1.0))[None]
    proj = project_strands(strand, cam)
    visible = proj.visible.copy()
    visible[0, 50:] = False
    half = ProjectedStrands(proj.uv, proj.depth, visible)
    _, cov_all = strand_orientation_image(proj, cam.height, cam.width)
    _, cov_half = strand_orientation_image(half, cam.height, cam.width)
    cols = np.flatnonzero(cov_half.any(0))
    assert cols.max() <= 32 and abs(cov_half.sum() - cov_all.sum() / 2) <= 2
    empty = ProjectedStrands(proj.uv, proj.depth, np.zeros_like(visible))
    theta, cov = strand_orientation_image(empty, cam.height, cam.width)
    assert not cov.any() and np.isnan(theta).all()
