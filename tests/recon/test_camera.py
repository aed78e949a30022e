"""Camera convention: look_at, pinhole projection, the COLMAP round trip."""

import numpy as np
import pycolmap
import pytest
import torch

from prior import GroomfitError
from recon.camera import (
    Camera,
    from_pycolmap,
    look_at,
    orbit_cameras,
    to_pycolmap,
    write_colmap,
)
from recon.distortion import project


def _project(c: Camera, pts: np.ndarray) -> np.ndarray:
    uv, _ = project(torch.from_numpy(pts), c)
    return uv.numpy()


def test_look_at_puts_target_at_principal_point_and_up_up():
    R, t = look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    c = Camera("a.png", [[100, 0, 31.5], [0, 100, 23.5], [0, 0, 1]], R, t, 48, 64)
    uv = _project(c, np.array([[0.0, 0.0, 0.0], [0.0, 0.1, 0.0], [0.1, 0.0, 0.0]]))
    np.testing.assert_allclose(uv[0], [31.5, 23.5], atol=1e-9)
    assert uv[1, 1] < uv[0, 1]  # world +y is up in the image
    # a camera facing the subject sees the subject's left (+x) on the image's right
    assert uv[2, 0] > uv[0, 0]
    np.testing.assert_allclose(c.center, [0, 0, 1], atol=1e-12)


def test_pinhole_matches_colmap_with_half_pixel_shift(tmp_path):
    cams = orbit_cameras(5, 64, seed=3)
    rng = np.random.default_rng(0)
    pts = rng.normal(scale=0.1, size=(50, 3))
    write_colmap(cams, tmp_path, points=pts)
    rec = pycolmap.Reconstruction(str(tmp_path))
    assert rec.num_points3D() == 50
    for image in rec.images.values():
        cam = rec.cameras[image.camera_id]
        ours = next(c for c in cams if c.name == image.name)
        back = from_pycolmap(cam, image.name, image.cam_from_world())
        np.testing.assert_allclose(back.K, ours.K, atol=1e-9)
        np.testing.assert_allclose(back.R, ours.R, atol=1e-9)
        np.testing.assert_allclose(back.t, ours.t, atol=1e-9)
        cam_pts = pts @ ours.R.T + ours.t
        colmap_uv = cam.img_from_cam(cam_pts)
        np.testing.assert_allclose(_project(ours, pts) + 0.5, colmap_uv, atol=1e-6)


def test_transformed_camera_sees_transformed_world_identically():
    cam = orbit_cameras(1, 64, seed=1)[0]
    rng = np.random.default_rng(1)
    pts = rng.normal(scale=0.1, size=(20, 3))
    a = np.radians(25)
    Rs = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    sim = np.eye(4)
    sim[:3, :3] = 1.7 * Rs
    sim[:3, 3] = [0.3, -0.1, 0.2]
    moved = pts @ sim[:3, :3].T + sim[:3, 3]
    np.testing.assert_allclose(_project(cam.transformed(sim), moved), _project(cam, pts), atol=1e-8)


def test_scaled_camera_keeps_pixel_centres():
    cam = orbit_cameras(1, 64)[0]
    half = cam.scaled(0.5)
    assert half.size == (32, 32)
    # the image centre stays the image centre
    np.testing.assert_allclose(half.K[:2, 2], [15.5, 15.5])


def test_orbit_cameras_cover_rings_and_look_at_target():
    cams = orbit_cameras(16, 128)
    assert len({c.name for c in cams}) == 16
    elevations = sorted(
        {round(float(np.degrees(np.arcsin(c.center[1] - 0.02) / 0.75)), 0) for c in cams}
    )
    assert len(elevations) >= 3
    for c in cams:
        uv = _project(c, np.array([[0.0, 0.02, 0.0]]))
        np.testing.assert_allclose(uv[0], [63.5, 63.5], atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"R": np.full((3, 3), np.nan)}, "not finite"),
        ({"R": 2 * np.eye(3)}, "not a rotation"),
        ({"model": "WEIRD"}, "unknown camera model"),
        ({"model": "OPENCV", "dist": (0.1,)}, "takes 4 distortion"),
        ({"K": np.eye(2)}, "expected K"),
    ],
)
def test_bad_cameras_are_rejected(kwargs, message):
    base = dict(name="v.png", K=np.eye(3), R=np.eye(3), t=np.zeros(3), height=4, width=4)
    base.update(kwargs)
    with pytest.raises(GroomfitError, match=message):
        Camera(**base)


def test_distortion_params_round_trip_through_pycolmap():
    R, t = look_at([0, 0, 1.0], [0, 0, 0])
    c = Camera(
        "d.png",
        [[300, 0, 31.5], [0, 310, 23.5], [0, 0, 1]],
        R,
        t,
        48,
        64,
        "OPENCV",
        (0.1, -0.02, 0.001, 0.002),
    )
    pc = to_pycolmap(c, 7)
    assert pc.model.name == "OPENCV"
    back = from_pycolmap(pc, c.name, pycolmap.Rigid3d(pycolmap.Rotation3d(c.R), c.t))
    assert back.dist == c.dist
    np.testing.assert_allclose(back.K, c.K)
