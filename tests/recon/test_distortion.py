"""Distorted projection against COLMAP's own, and the undistortion maps."""

import cv2
import numpy as np
import pycolmap
import pytest
import torch

from prior import GroomfitError
from recon.camera import Camera, from_pycolmap
from recon.distortion import (
    SUPPORTED_MODELS,
    distort,
    project,
    pycolmap_undistortion_maps,
    undistortion_maps,
)

# distortion parameters (COLMAP order) strong enough to move pixels by a few px
PARAMS = {
    "SIMPLE_PINHOLE": [],
    "PINHOLE": [],
    "SIMPLE_RADIAL": [-0.15],
    "RADIAL": [-0.15, 0.04],
    "OPENCV": [-0.2, 0.05, 0.003, -0.002],
    "FULL_OPENCV": [-0.2, 0.05, 0.003, -0.002, 0.01, 0.05, -0.01, 0.002],
    "FOV": [0.8],
    "SIMPLE_RADIAL_FISHEYE": [0.08],
    "RADIAL_FISHEYE": [0.08, -0.02],
    "OPENCV_FISHEYE": [0.08, -0.02, 0.01, -0.004],
    "THIN_PRISM_FISHEYE": [0.08, -0.02, 0.003, -0.002, 0.01, -0.004, 0.002, -0.001],
    "RAD_TAN_THIN_PRISM_FISHEYE": [0.08, -0.02, 0.01, -0.004, 0.002, -0.001,
                                   0.003, -0.002, 0.002, -0.001, 0.001, 0.0005],
    "SIMPLE_FISHEYE": [],
    "FISHEYE": [],
    "SIMPLE_DIVISION": [-0.15],
    "DIVISION": [0.15],
    "EUCM": [0.6, 1.1],
}  # fmt: skip
# models recon.camera.Camera can hold (its parameter table)
CAMERA_MODELS = [m for m in SUPPORTED_MODELS if m not in ("RAD_TAN_THIN_PRISM_FISHEYE", "EUCM")]


@pytest.fixture(scope="module")
def scene():
    """A small pycolmap synthetic scene: 4 posed images of 64x48 and 40 points."""
    pycolmap.set_random_seed(0)
    opts = pycolmap.SyntheticDatasetOptions()
    opts.num_rigs = 2
    opts.num_cameras_per_rig = 1
    opts.num_frames_per_rig = 2
    opts.num_points3D = 40
    opts.camera_width, opts.camera_height = 64, 48
    opts.camera_model_id = pycolmap.CameraModelId.SIMPLE_RADIAL
    opts.camera_params = [60.0, 32.0, 24.0, 0.05]
    rec = pycolmap.synthesize_dataset(opts)
    pts = np.array([p.xyz for p in rec.points3D.values()])
    poses = [im.cam_from_world() for im in sorted(rec.images.values(), key=lambda i: i.name)]
    return pts, poses


def _pycolmap_camera(model: str) -> pycolmap.Camera:
    cam = pycolmap.Camera.create_from_model_id(
        1, getattr(pycolmap.CameraModelId, model), 60.0, 64, 48
    )
    nf = len(cam.focal_length_idxs())
    params = list(cam.params)
    params[:nf] = [60.0, 63.0][:nf]
    params[nf : nf + 2] = [31.3, 24.6]
    params[nf + 2 :] = PARAMS[model]
    cam.params = params
    return cam


def test_every_colmap_perspective_model_is_supported():
    names = {m for m in pycolmap.CameraModelId.__members__ if m not in ("INVALID",)}
    assert names - set(SUPPORTED_MODELS) == {"EQUIRECTANGULAR"}


@pytest.mark.parametrize("model", CAMERA_MODELS)
def test_project_matches_colmap(scene, model):
    pts, poses = scene
    cam = _pycolmap_camera(model)
    for pose in poses:
        ours = from_pycolmap(cam, "a.png", pose)
        m = pose.matrix()
        ref = cam.img_from_cam(pts @ m[:, :3].T + m[:, 3]) - 0.5
        assert np.isfinite(ref).all()
        uv, depth = project(torch.from_numpy(pts), ours)
        np.testing.assert_allclose(uv.numpy(), ref, atol=0.01)
        np.testing.assert_allclose(depth.numpy(), (pts @ m[:, :3].T + m[:, 3])[:, 2], atol=1e-12)
        # float32 on the way in, float32 out
        uv32, _ = project(torch.from_numpy(pts).float(), ours)
        assert uv32.dtype == torch.float32
        np.testing.assert_allclose(uv32.numpy(), ref, atol=0.01)


@pytest.mark.parametrize("model", ["RAD_TAN_THIN_PRISM_FISHEYE", "EUCM"])
def test_distort_matches_colmap_for_models_camera_cannot_hold(model):
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.5, 0.5, size=(100, 2))
    cam = _pycolmap_camera(model)
    ref = cam.img_from_cam(np.c_[xy, np.ones(len(xy))])
    d = distort(torch.from_numpy(xy), model, PARAMS[model]).numpy()
    ours = d * [60.0, 63.0] + [31.3, 24.6]
    np.testing.assert_allclose(ours, ref, atol=1e-9)


@pytest.mark.parametrize(
    "model", ["OPENCV", "FULL_OPENCV", "FOV", "OPENCV_FISHEYE", "THIN_PRISM_FISHEYE", "DIVISION"]
)
def test_project_is_differentiable(scene, model):
    pts, poses = scene
    cam = from_pycolmap(_pycolmap_camera(model), "a.png", poses[0])
    x = torch.from_numpy(pts[:5]).clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: project(p, cam)[0], (x,))
    # a point on the optical axis has finite gradients too (the fisheye angle and FOV
    # radius use series there)
    axis = torch.from_numpy(cam.center + 2.0 * cam.R[2]).requires_grad_(True)
    uv, _ = project(axis, cam)
    uv.sum().backward()
    assert torch.isfinite(axis.grad).all()
    np.testing.assert_allclose(uv.detach().numpy(), cam.K[:2, 2], atol=1e-9)


def test_unsupported_model_says_to_undistort():
    with pytest.raises(GroomfitError, match="EQUIRECTANGULAR.*undistort=True"):
        distort(torch.zeros(1, 2), "EQUIRECTANGULAR", [])
    cam = Camera("v.png", np.eye(3), np.eye(3), np.zeros(3), 8, 8)
    object.__setattr__(cam, "model", "EQUIRECTANGULAR")  # not a model Camera accepts
    with pytest.raises(GroomfitError, match="'v.png'.*EQUIRECTANGULAR.*undistort=True"):
        project(torch.zeros(1, 3), cam)
    with pytest.raises(GroomfitError, match="takes 4"):
        distort(torch.zeros(1, 2), "OPENCV", [0.1])


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    x0, y0 = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    fx, fy = uv[:, 0] - x0, uv[:, 1] - y0
    a, b = img[y0, x0], img[y0, x0 + 1]
    c, d = img[y0 + 1, x0], img[y0 + 1, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


@pytest.mark.parametrize("model", [m for m in CAMERA_MODELS if "PINHOLE" not in m])
def test_undistortion_maps_send_pinhole_pixels_to_distorted_ones(scene, model):
    pts, poses = scene
    distorted = from_pycolmap(_pycolmap_camera(model), "a.png", poses[0])
    pinhole, map_x, map_y = undistortion_maps(distorted)
    assert pinhole.model == "PINHOLE" and pinhole.size == distorted.size
    np.testing.assert_allclose(pinhole.K[:2, 2], distorted.K[:2, 2])
    np.testing.assert_allclose(pinhole.R, distorted.R)
    assert map_x.shape == map_y.shape == (48, 64) and map_x.dtype == np.float32
    x = torch.from_numpy(pts)
    q, _ = project(x, pinhole)
    p, _ = project(x, distorted)
    q = q.numpy()
    inside = (q[:, 0] > 1) & (q[:, 0] < 62) & (q[:, 1] > 1) & (q[:, 1] < 46)
    assert inside.sum() > 20
    looked_up = np.stack([_bilinear(map_x, q[inside]), _bilinear(map_y, q[inside])], axis=1)
    np.testing.assert_allclose(looked_up, p.numpy()[inside], atol=0.05)
    # and the remapped image of a bright dot sits where the pinhole camera puts it
    i = int(np.argmin(np.linalg.norm(q - [31.5, 23.5], axis=1)))
    img = np.zeros((48, 64), np.float32)
    img[round(float(p[i, 1])), round(float(p[i, 0]))] = 1.0
    out = cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR)
    assert np.linalg.norm(np.unravel_index(np.argmax(out), out.shape)[::-1] - q[i]) < 1.5


def test_pycolmap_maps_handle_models_camera_cannot_hold():
    cam = _pycolmap_camera("EUCM")
    pinhole, map_x, map_y = pycolmap_undistortion_maps(cam)
    assert pinhole.model.name == "PINHOLE"
    # the principal point maps to itself
    c = np.array([cam.principal_point_x, cam.principal_point_y]) - 0.5
    np.testing.assert_allclose([_bilinear(map_x, c[None])[0], _bilinear(map_y, c[None])[0]], c,
                               atol=1e-4)  # fmt: skip
    eq = pycolmap.Camera(model="EQUIRECTANGULAR", width=64, height=48, params=[64, 48])
    with pytest.raises(GroomfitError, match="EQUIRECTANGULAR"):
        pycolmap_undistortion_maps(eq)
