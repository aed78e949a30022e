"""Capture loading: COLMAP bin/txt, transforms.json and cameras.npz of one pycolmap
synthetic scene, undistortion, resizing, automatic masks, and every bad input."""

import json
import shutil
import warnings

import cv2
import numpy as np
import pycolmap
import pytest
import torch

from prior import GroomfitError
from prior.formats.ply import write_elements
from recon.camera import from_pycolmap
from recon.capture import load_capture
from recon.distortion import project
from recon.masks import auto_hair_mask
from tests.conftest import tiny_capture

W, H = 64, 48


def _scene() -> pycolmap.Reconstruction:
    """4 posed images (2 rigs x 2 frames) of 64x48, 40 points; camera 1 is
    SIMPLE_RADIAL, camera 2 OPENCV."""
    pycolmap.set_random_seed(0)
    opts = pycolmap.SyntheticDatasetOptions()
    opts.num_rigs = 2
    opts.num_cameras_per_rig = 1
    opts.num_frames_per_rig = 2
    opts.num_points3D = 40
    opts.camera_width, opts.camera_height = W, H
    opts.camera_model_id = pycolmap.CameraModelId.SIMPLE_RADIAL
    opts.camera_params = [60.0, 32.0, 24.0, -0.4]
    rec = pycolmap.synthesize_dataset(opts)
    cam = rec.cameras[2]
    cam.model = pycolmap.CameraModelId.OPENCV
    cam.params = [60.0, 62.0, 31.3, 24.6, -0.4, 0.1, 0.003, -0.002]
    return rec


@pytest.fixture(scope="module")
def rec():
    return _scene()


def _images(rec):
    return sorted(rec.images.values(), key=lambda im: im.name)


def _points(rec):
    return np.array([p.xyz for p in rec.points3D.values()])


def _stem(name: str) -> str:
    return name.rsplit(".", 1)[0]


def _isolated(q: np.ndarray) -> list[int]:
    """Indices of pixels ``q (P, 2)`` at least 14 px apart and 7 px inside the image,
    farthest from the centre (most distorted) first."""
    chosen: list[int] = []
    for i in np.argsort(-np.linalg.norm(q - [W / 2, H / 2], axis=1)):
        inside = 7 <= q[i, 0] <= W - 8 and 7 <= q[i, 1] <= H - 8
        if inside and all(np.linalg.norm(q[i] - q[j]) >= 14 for j in chosen):
            chosen.append(int(i))
    return chosen


def _write_photos(root, rec, *, blobs: bool = False):
    """A textured photo and a rectangular hair mask per image. With ``blobs``, each
    photo shows bright Gaussian dots (sigma 1.5 px) around the rays of a few isolated
    3D points (farthest from the centre first), drawn in pinhole pixel space so they come out round after
    undistortion."""
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "masks").mkdir(exist_ok=True)
    rng = np.random.default_rng(0)
    pts = _points(rec)
    for im in _images(rec):
        img = rng.integers(0, 60, size=(H, W, 3), dtype=np.uint8)
        if blobs:
            cam = rec.cameras[im.camera_id]
            f = np.array([cam.focal_length_x, cam.focal_length_y])
            c = np.array([cam.principal_point_x, cam.principal_point_y]) - 0.5
            m = im.cam_from_world().matrix()
            pc = pts @ m[:, :3].T + m[:, 3]
            centres = pc[:, :2] / pc[:, 2:]
            centres = centres[_isolated(centres * f + c)]
            xs, ys = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
            rays = cam.cam_from_img(np.stack([xs.ravel(), ys.ravel()], 1))
            d2 = (((rays[:, None] - centres[None]) * f) ** 2).sum(-1).min(axis=1)
            d2 = np.nan_to_num(d2, nan=1e6)  # pixels whose ray COLMAP cannot lift
            img = np.repeat((255 * np.exp(-d2 / (2 * 1.5**2))).reshape(H, W, 1), 3, 2)
            img = np.round(img).astype(np.uint8)
        cv2.imwrite(str(root / "images" / im.name), img)
        mask = np.zeros((H, W), np.uint8)
        mask[5:30, 10:50] = 255
        cv2.imwrite(str(root / "masks" / f"{_stem(im.name)}.png"), mask)


def _write_transforms(rec, path):
    """nerfstudio transforms.json (per-frame intrinsics, OpenGL camera-to-world)."""
    frames = []
    for im in _images(rec):
        cam = rec.cameras[im.camera_id]
        p = list(cam.params)
        if cam.model.name == "SIMPLE_RADIAL":
            intr = dict(fl_x=p[0], fl_y=p[0], cx=p[1], cy=p[2], k1=p[3])
        else:
            intr = dict(fl_x=p[0], fl_y=p[1], cx=p[2], cy=p[3], k1=p[4], k2=p[5], p1=p[6], p2=p[7])
        w2c = np.eye(4)
        w2c[:3] = im.cam_from_world().matrix()
        c2w = np.linalg.inv(w2c)
        c2w[:3, 1:3] *= -1
        frames.append(dict(file_path=f"images/{im.name}", transform_matrix=c2w.tolist(), **intr))
    pts = _points(rec)
    write_elements(
        path.parent / "sparse_pc.ply",
        {"vertex": {k: pts[:, i].astype(np.float64) for i, k in enumerate("xyz")}},
    )
    data = dict(camera_model="OPENCV", w=W, h=H, frames=frames, ply_file_path="sparse_pc.ply")
    path.write_text(json.dumps(data))


def _write_npz(rec, path, *, scale_mat=None):
    """IDR cameras.npz: world_mat_i = s * K [R | t] (pixel centres at integers), with a
    different scale and sign per view."""
    arrays = {}
    for i, im in enumerate(_images(rec)):
        cam = from_pycolmap(rec.cameras[im.camera_id], im.name, im.cam_from_world())
        wm = np.eye(4)
        wm[:3] = cam.K @ np.c_[cam.R, cam.t]
        arrays[f"world_mat_{i}"] = wm * (-2.5 if i % 2 else 0.7)
        if scale_mat is not None:
            arrays[f"scale_mat_{i}"] = scale_mat
    np.savez(path, **arrays)


def _capture(tmp_path, rec, kind="bin", **kw):
    root = tmp_path / "cap"
    _write_photos(root, rec, **kw)
    if kind in ("bin", "txt"):
        (root / "sparse" / "0").mkdir(parents=True)
        if kind == "bin":
            rec.write(str(root / "sparse" / "0"))
        else:
            rec.write_text(str(root / "sparse" / "0"))
    elif kind == "transforms":
        _write_transforms(rec, root / "transforms.json")
    elif kind == "npz":
        _write_npz(rec, root / "cameras.npz")
    return root


def _colmap_uv(rec, im, pts):
    m = im.cam_from_world().matrix()
    return rec.cameras[im.camera_id].img_from_cam(pts @ m[:, :3].T + m[:, 3]) - 0.5


@pytest.mark.parametrize("kind", ["bin", "txt", "transforms"])
def test_distorted_cameras_load_and_project_like_colmap(tmp_path, rec, kind):
    cap = load_capture(_capture(tmp_path, rec, kind), undistort=False)
    assert cap.source == ("transforms" if kind == "transforms" else "colmap")
    assert [v.stem for v in cap.views] == [_stem(im.name) for im in _images(rec)]
    pts = _points(rec)
    np.testing.assert_allclose(cap.points, pts, atol=1e-12)
    for view, im in zip(cap.views, _images(rec), strict=True):
        ref = from_pycolmap(rec.cameras[im.camera_id], im.name, im.cam_from_world())
        assert view.camera.name == im.name and view.camera.size == (H, W)
        np.testing.assert_allclose(view.camera.K, ref.K, atol=1e-9)
        np.testing.assert_allclose(view.camera.R, ref.R, atol=1e-9)
        np.testing.assert_allclose(view.camera.t, ref.t, atol=1e-9)
        assert view.camera.model != "PINHOLE"
        uv, depth = project(torch.from_numpy(pts), view.camera)
        np.testing.assert_allclose(uv.numpy(), _colmap_uv(rec, im, pts), atol=0.01)
        assert (depth > 0).all()
        assert view.image.shape == (H, W, 3) and view.image.dtype == np.uint8
        assert view.mask.dtype == bool and view.mask.sum() == 25 * 40


def test_undistorted_views_are_pinhole_and_dots_land_on_the_pinhole_projection(tmp_path, rec):
    cap = load_capture(_capture(tmp_path, rec, blobs=True))
    pts = _points(rec)
    for view, im in zip(cap.views, _images(rec), strict=True):
        ref = from_pycolmap(rec.cameras[im.camera_id], im.name, im.cam_from_world())
        cam = view.camera
        assert cam.model == "PINHOLE" and cam.size == (H, W)
        np.testing.assert_allclose(cam.K[:2, 2], ref.K[:2, 2])
        np.testing.assert_allclose(np.diag(cam.K)[:2], np.diag(ref.K)[:2])
        q, _ = project(torch.from_numpy(pts), cam)
        q = q.numpy()
        chosen = _isolated(q)
        assert chosen
        for i in chosen:
            # intensity centroid of the dot in the undistorted photo = pinhole projection
            x0, y0 = np.round(q[i]).astype(int)
            win = view.image[y0 - 5 : y0 + 6, x0 - 5 : x0 + 6, 0].astype(np.float64)
            ys, xs = np.mgrid[y0 - 5 : y0 + 6, x0 - 5 : x0 + 6]
            centroid = np.array([(win * xs).sum(), (win * ys).sum()]) / win.sum()
            np.testing.assert_allclose(centroid, q[i], atol=0.05)
        # the photos were distorted: the distorted projections are elsewhere
        p, _ = project(torch.from_numpy(pts[chosen]), ref)
        assert np.abs(p.numpy() - q[chosen]).max() > 0.15  # > 3x the tolerance above


def test_npz_cameras_decompose_to_the_original_world(tmp_path, rec):
    root = _capture(tmp_path, rec, "npz")
    scale_mat = np.diag([1.7, 1.7, 1.7, 1.0])
    scale_mat[:3, 3] = [0.1, -0.2, 0.3]
    _write_npz(rec, root / "cameras.npz", scale_mat=scale_mat)
    cap = load_capture(root)
    assert cap.source == "npz" and cap.points is None
    np.testing.assert_allclose(cap.normalization, scale_mat)
    pts = _points(rec)
    for view, im in zip(cap.views, _images(rec), strict=True):
        ref = from_pycolmap(rec.cameras[im.camera_id], im.name, im.cam_from_world())
        np.testing.assert_allclose(view.camera.K, ref.K, atol=1e-8)
        np.testing.assert_allclose(view.camera.R, ref.R, atol=1e-9)
        np.testing.assert_allclose(view.camera.t, ref.t, atol=1e-8)
        assert abs(np.linalg.det(view.camera.R) - 1) < 1e-9
        uv, _ = project(torch.from_numpy(pts), view.camera)
        Pw = ref.K @ np.c_[ref.R, ref.t]
        hom = np.c_[pts, np.ones(len(pts))] @ Pw.T
        np.testing.assert_allclose(uv.numpy(), hom[:, :2] / hom[:, 2:], atol=1e-6)


def test_source_priority_and_explicit_cameras(tmp_path, rec):
    root = _capture(tmp_path, rec, "bin")
    _write_transforms(rec, root / "transforms.json")
    _write_npz(rec, root / "cameras.npz")
    assert load_capture(root).source == "colmap"
    assert load_capture(root, cameras=root / "transforms.json").source == "transforms"
    assert load_capture(root, cameras=root / "cameras.npz").source == "npz"
    assert load_capture(root, cameras=root / "sparse").source == "colmap"
    shutil.rmtree(root / "sparse")
    assert load_capture(root).source == "transforms"
    (root / "transforms.json").unlink()
    assert load_capture(root).source == "npz"
    with pytest.raises(GroomfitError, match="unknown camera source"):
        load_capture(root, cameras=root / "images" / "camera000001_frame000000.png")


def test_instant_ngp_angles_and_fisheye(tmp_path, rec):
    root = _capture(tmp_path, rec, "transforms")
    data = json.loads((root / "transforms.json").read_text())
    angle = 2 * np.arctan(0.5 * W / 50.0)
    for fr in data["frames"]:
        for k in ("fl_x", "fl_y", "cx", "cy", "k1", "k2", "p1", "p2"):
            fr.pop(k, None)
    data.update(camera_angle_x=angle, camera_model=None, is_fisheye=True, k1=0.05)
    del data["camera_model"], data["w"], data["h"]
    (root / "transforms.json").write_text(json.dumps(data))
    cap = load_capture(root, undistort=False)
    cam = cap.views[0].camera
    assert cam.model == "OPENCV_FISHEYE" and cam.dist == (0.05, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(cam.K[0, 0], 50.0)
    np.testing.assert_allclose(cam.K[1, 1], 50.0)
    np.testing.assert_allclose(cam.K[:2, 2], [(W - 1) / 2, (H - 1) / 2])


def test_max_size_shrinks_views_consistently(tmp_path, rec):
    root = _capture(tmp_path, rec, blobs=True)
    full = load_capture(root)
    small = load_capture(root, max_size=32)
    pts = torch.from_numpy(_points(rec))
    for a, b in zip(full.views, small.views, strict=True):
        assert b.image.shape == (24, 32, 3) and b.mask.shape == (24, 32)
        assert b.camera.size == (24, 32)
        ua, _ = project(pts, a.camera)
        ub, _ = project(pts, b.camera)
        # pixel centres at integers: u_small = (u + 0.5) / 2 - 0.5
        np.testing.assert_allclose(ub.numpy(), (ua.numpy() + 0.5) / 2 - 0.5, atol=1e-9)
        assert b.mask.sum() == pytest.approx(a.mask.sum() / 4, rel=0.15)


def test_head_transform_and_unposed_photos(tmp_path, rec):
    root = _capture(tmp_path, rec)
    sim = np.eye(4)
    sim[:3, :3] = 0.9 * np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    sim[:3, 3] = [0.1, 0.2, 0.3]
    (root / "head_transform.json").write_text(json.dumps({"matrix": sim.tolist()}))
    cv2.imwrite(str(root / "images" / "extra.png"), np.zeros((H, W, 3), np.uint8))
    with pytest.warns(UserWarning, match="1 photo.*no camera.*extra"):
        cap = load_capture(root)
    np.testing.assert_allclose(cap.head_transform.matrix, sim)
    np.testing.assert_array_equal(cap.head_transform.per_axis_scale, np.ones(3))
    assert "extra" not in [v.stem for v in cap.views] and len(cap) == 4
    (root / "head_transform.json").write_text(json.dumps({"matrix": (sim * [1, 2, 1, 1]).tolist()}))
    _expect(root, "head_transform.json: matrix is not a similarity")
    (root / "head_transform.json").write_text(json.dumps({"m": 1}))
    _expect(root, "head_transform.json: expected an object with a 'matrix' key")
    (root / "head_transform.json").write_text(
        json.dumps({"matrix": sim.tolist(), "per_axis_scale": [1, -1, 1]})
    )
    _expect(root, "head_transform.json: per_axis_scale must be 3 positive numbers")


def test_head_transform_per_axis_scale_is_the_fits(tmp_path, rec):
    """The capture reads ``head_transform.json`` as the reconstruction does
    (:func:`recon.align.load_head_alignment`), per-axis scale included."""
    from recon.align import load_head_alignment

    root = _capture(tmp_path, rec)
    sim = np.eye(4)
    sim[:3, :3] = 0.9 * np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    sim[:3, 3] = [0.1, 0.2, 0.3]
    path = root / "head_transform.json"
    path.write_text(json.dumps({"matrix": sim.tolist(), "per_axis_scale": [1.1, 0.9, 1.05]}))
    ours = load_capture(root).head_transform
    fits = load_head_alignment(path)
    np.testing.assert_array_equal(ours.affine, fits.affine)
    x = np.array([[0.05, 0.1, -0.02]])
    np.testing.assert_allclose(
        ours.to_capture(x), (x * [1.1, 0.9, 1.05]) @ sim[:3, :3].T + sim[:3, 3]
    )


def test_unregistered_colmap_images_are_skipped(tmp_path):
    rec = _scene()
    im = _images(rec)[0]
    rec.deregister_frame(im.frame_id)
    root = _capture(tmp_path, rec)
    with pytest.warns(UserWarning, match="no camera"):
        cap = load_capture(root)
    assert _stem(im.name) not in [v.stem for v in cap.views] and len(cap) == 3


def _portrait(seed: int):
    """A head test card: background gradient, skin-coloured face with eyes and mouth,
    and brown hair (on top and at the sides) made of fine streaks, as strands are."""
    rng = np.random.default_rng(seed)
    h, w = 160, 128
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.empty((h, w, 3), np.float32)
    img[:] = np.array([150, 170, 200]) * (0.8 + 0.2 * yy[..., None] / h)
    cx, cy = w / 2 + rng.uniform(-4, 4), h * 0.55
    face = ((xx - cx) / (0.28 * w)) ** 2 + ((yy - cy) / (0.3 * h)) ** 2 < 1
    img[face] = np.array([225, 175, 145]) * (0.85 + 0.15 * np.cos((xx[face] - cx) / 12))[:, None]
    for ex in (-0.1, 0.1):
        img[((xx - cx - ex * w) / 5) ** 2 + ((yy - cy + 6) / 3) ** 2 < 1] = [40, 30, 30]
    img[(np.abs(xx - cx) < 10) & (np.abs(yy - cy - 25) < 2)] = [170, 80, 80]
    outer = ((xx - cx) / (0.34 * w)) ** 2 + ((yy - cy + 0.08 * h) / (0.36 * h)) ** 2 < 1
    hair = outer & ((yy < cy - 0.12 * h) | ((np.abs(xx - cx) > 0.24 * w) & (yy < cy + 0.15 * h)))
    streaks = cv2.GaussianBlur(rng.normal(size=(h, w)).astype(np.float32), (1, 15), 0, sigmaY=6)
    streaks = 0.8 + 0.6 * streaks / streaks.std()
    img[hair] = np.array([90, 60, 40]) * np.clip(streaks[hair], 0.2, 2.0)[:, None]
    img += rng.normal(0, 2, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), hair


def test_auto_hair_mask_finds_the_hair_of_a_test_card():
    for seed in range(2):
        img, truth = _portrait(seed)
        mask = auto_hair_mask(img)
        iou = (mask & truth).sum() / (mask | truth).sum()
        assert iou > 0.9, iou


def test_auto_masks_when_masks_are_missing(tmp_path, rec):
    root = tmp_path / "cap"
    (root / "images").mkdir(parents=True)
    (root / "sparse" / "0").mkdir(parents=True)
    rec.write(str(root / "sparse" / "0"))
    for im in _images(rec):
        img, _ = _portrait(0)
        cv2.imwrite(str(root / "images" / im.name), cv2.resize(img[16:136, :], (W, H))[..., ::-1])
    with pytest.raises(GroomfitError, match="no masks/ folder.*auto_masks=True"):
        load_capture(root)
    with pytest.warns(UserWarning, match="approximate automatic hair masks"):
        cap = load_capture(root, auto_masks=True)
    assert cap.auto_masks and all(v.mask.any() and not v.mask.all() for v in cap.views)


# ---------------------------------------------------------------- bad input


def _expect(root, pattern, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(GroomfitError, match=pattern) as info:
            load_capture(root, **kw)
    assert "\n" not in str(info.value)
    return str(info.value)


V0 = "camera000001_frame000000"


def test_folder_level_errors(tmp_path, rec):
    _expect(tmp_path / "nope", "folder not found")
    root = _capture(tmp_path, rec)
    shutil.rmtree(root / "sparse")
    _expect(root, "no cameras; expected sparse/0/")
    root = _capture(tmp_path / "b", rec)
    for p in (root / "images").iterdir():
        p.unlink()
    _expect(root, "images/ has no .png")
    shutil.rmtree(root / "images")
    _expect(root, "no images/ folder")


@pytest.mark.parametrize(
    "break_it, pattern",
    [
        ("missing_mask", f"view '{V0}': no mask masks/{V0}.png"),
        ("extra_mask", "view 'ghost': mask masks/ghost.png has no photo"),
        ("mask_size", f"view '{V0}': masks/{V0}.png is 32x32 but images/{V0}.png is 64x48"),
        ("image_size", f"view '{V0}': images/{V0}.png is 32x32 but its camera says 64x48"),
        ("empty_mask", f"view '{V0}': mask masks/{V0}.png has no hair pixels"),
        ("no_file", f"view '{V0}': COLMAP image '{V0}.png' has no file"),
        ("unreadable", f"view '{V0}': images/{V0}.png is not a readable image"),
        ("unreadable_mask", f"view '{V0}': masks/{V0}.png is not a readable image"),
        ("duplicate_stem", f"view '{V0}': two photos share the stem"),
    ],
)
def test_bad_files_name_the_view(tmp_path, rec, break_it, pattern):
    root = _capture(tmp_path, rec)
    img, mask = root / "images" / f"{V0}.png", root / "masks" / f"{V0}.png"
    if break_it == "missing_mask":
        mask.unlink()
    elif break_it == "extra_mask":
        shutil.copy(mask, root / "masks" / "ghost.png")
    elif break_it == "mask_size":
        cv2.imwrite(str(mask), np.full((32, 32), 255, np.uint8))
    elif break_it == "image_size":
        cv2.imwrite(str(img), np.zeros((32, 32, 3), np.uint8))
    elif break_it == "empty_mask":
        cv2.imwrite(str(mask), np.zeros((H, W), np.uint8))
    elif break_it == "no_file":
        img.unlink()
        mask.unlink()
    elif break_it == "unreadable":
        img.write_bytes(b"not a png")
    elif break_it == "unreadable_mask":
        mask.write_bytes(b"")
    elif break_it == "duplicate_stem":
        shutil.copy(img, img.with_suffix(".jpg"))
    _expect(root, pattern)


def test_mask_encodings(tmp_path, rec):
    root = _capture(tmp_path, rec)
    mask = np.zeros((H, W), np.uint8)
    mask[:10, :10] = 1  # a 0/1 mask
    cv2.imwrite(str(root / "masks" / f"{V0}.png"), mask)
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[:5, :5, 1] = 200  # a colour mask
    name = _stem(_images(rec)[1].name)
    cv2.imwrite(str(root / "masks" / f"{name}.png"), rgb)
    rgba = np.full((H, W, 4), 255, np.uint8)
    rgba[..., 3] = 0
    rgba[:4, :5, 3] = 255  # white, the mask in alpha
    cv2.imwrite(str(root / "masks" / f"{_stem(_images(rec)[2].name)}.png"), rgba)
    bilevel = np.zeros((H, W), np.uint8)
    bilevel[:3, :3] = 255
    cv2.imwrite(
        str(root / "masks" / f"{_stem(_images(rec)[3].name)}.png"),
        bilevel,
        [cv2.IMWRITE_PNG_BILEVEL, 1],  # a 1-bit PNG
    )
    cap = load_capture(root, undistort=False)
    assert [v.mask.sum() for v in cap.views] == [100, 25, 20, 9]


def test_unsupported_and_non_finite_cameras(tmp_path):
    rec = _scene()
    cam = rec.cameras[1]
    cam.model = pycolmap.CameraModelId.EQUIRECTANGULAR
    cam.params = [W, H]
    root = _capture(tmp_path / "a", rec)
    _expect(root, f"view '{V0}': unsupported camera model EQUIRECTANGULAR")

    rec = _scene()
    rec.cameras[1].params = [float("nan"), 32.0, 24.0, 0.0]
    _expect(_capture(tmp_path / "b", rec), f"view '{V0}': .*non-finite")

    rec = _scene()
    root = _capture(tmp_path / "c", rec, "transforms")
    data = json.loads((root / "transforms.json").read_text())
    data["frames"][0]["transform_matrix"][0][3] = float("nan")
    (root / "transforms.json").write_text(json.dumps(data))
    _expect(root, f"view '{V0}': transforms.json frame 0 has non-finite")
    data["frames"][0]["transform_matrix"][0][3] = 0.0
    data["frames"][0]["fl_x"] = float("inf")
    (root / "transforms.json").write_text(json.dumps(data))
    _expect(root, f"view '{V0}': transforms.json frame 0 has non-finite")
    data["frames"][0]["fl_x"] = 60.0
    data["camera_model"] = "EQUIRECTANGULAR"
    (root / "transforms.json").write_text(json.dumps(data))
    _expect(root, f"view '{V0}': transforms.json frame 0: unsupported camera model EQUIRECTANGULAR")
    data["camera_model"] = "OPENCV"
    data["frames"][0]["file_path"] = "images/missing.png"
    (root / "transforms.json").write_text(json.dumps(data))
    _expect(root, "view 'missing': transforms.json frame 0 .* has no file in images/")

    root = _capture(tmp_path / "d", rec, "npz")
    arrays = dict(np.load(root / "cameras.npz"))
    arrays["world_mat_0"] = arrays["world_mat_0"].copy()
    arrays["world_mat_0"][1, 2] = np.inf
    np.savez(root / "cameras.npz", **arrays)
    _expect(root, f"view '{V0}': cameras.npz world_mat_0 has non-finite")
    del arrays["world_mat_3"]
    np.savez(root / "cameras.npz", **arrays)
    _expect(root, "3 world_mat_<i> but images/ has 4 photos")


def test_undistort_false_keeps_an_eucm_camera_and_projects_like_colmap(tmp_path):
    rec = _scene()
    cam = rec.cameras[1]
    cam.model = pycolmap.CameraModelId.EUCM
    cam.params = [60.0, 60.0, 32.0, 24.0, 0.6, 1.1]
    root = _capture(tmp_path, rec)
    kept = load_capture(root, undistort=False)
    view = next(v for v in kept.views if v.camera.model == "EUCM")
    image = next(im for im in rec.images.values() if _stem(im.name) == view.stem)
    pts = _points(rec)
    cam_pts = pts @ view.camera.R.T + view.camera.t
    front = cam_pts[:, 2] > 0.1
    uv, _ = project(torch.from_numpy(pts[front]), view.camera)
    want = rec.cameras[image.camera_id].img_from_cam(cam_pts[front]) - 0.5
    np.testing.assert_allclose(uv.numpy(), want, atol=0.01)
    cap = load_capture(root)  # undistorting works for every pycolmap model
    assert cap.views[0].camera.model == "PINHOLE"


def _text_model_capture(folder):
    """A tiny capture whose COLMAP model is written as text by pycolmap."""
    import os

    cap = tiny_capture(folder, "bob", 3, 500, views=3)
    import pycolmap  # after the render: cv2 writes the PNGs first

    model = next((cap / "sparse").rglob("cameras.*")).parent
    rec = pycolmap.Reconstruction(str(model))
    for f in os.listdir(model):
        os.remove(model / f)
    rec.write_text(str(model))
    return cap, model


def test_a_bad_colmap_text_model_names_the_camera_or_image(tmp_path):
    cap, model = _text_model_capture(tmp_path / "cap")
    assert len(load_capture(cap).views) == 3  # the text model as pycolmap writes it
    cameras, images = (model / "cameras.txt").read_text(), (model / "images.txt").read_text()
    (model / "cameras.txt").write_text(cameras.replace(" PINHOLE ", " PINHOLY ", 1))
    with pytest.raises(
        GroomfitError, match=r"cameras.txt: camera 1: unknown camera model 'PINHOLY'"
    ):
        load_capture(cap)
    (model / "cameras.txt").write_text(cameras.replace(" PINHOLE ", " OPENCV ", 1))
    with pytest.raises(GroomfitError, match="camera 1: OPENCV takes 8 parameters, not 4"):
        load_capture(cap)
    (model / "cameras.txt").write_text(cameras)
    lines = images.split("\n")
    first = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#"))
    fields = lines[first].split()
    fields[5] = "nan"
    lines[first] = " ".join(fields)
    (model / "images.txt").write_text("\n".join(lines))
    with pytest.raises(
        GroomfitError, match=rf"images.txt: image {fields[0]} \({fields[9]}\): its pose"
    ):
        load_capture(cap)
