"""recon.calibrate: SfM with pycolmap on a ray-cast, textured synthetic scene
(tests/recon/calibrate_scene.py) with pinned intrinsics, the capture folder it
writes, per-image cameras, intrinsics parsing, calibrating in place."""

from __future__ import annotations

import time
import warnings

import cv2
import numpy as np
import pycolmap
import pytest

from prior import GroomfitError
from recon.calibrate import calibrate, parse_intrinsics
from recon.camera import Camera
from recon.capture import load_capture
from tests.recon.calibrate_scene import SIZE, SQUARE, VIEWS, write_photos


def _pinned_intrinsics(cameras: list[Camera]) -> tuple[float, float, float, float]:
    K = cameras[0].K
    return (K[0, 0], K[1, 1], K[0, 2], K[1, 2])


@pytest.fixture(scope="module")
def pinned(calibrate_scene):
    """``(result, seconds)`` of calibrating the scene with its true intrinsics."""
    root, cameras = calibrate_scene
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # >= 90 % must register: no warning
        result = calibrate(
            root / "photos",
            root / "capture",
            intrinsics=_pinned_intrinsics(cameras),
            masks_dir=root / "masks",
            progress=False,
        )
    seconds = time.perf_counter() - start
    print(f"\ncalibrate ({VIEWS} views of {SIZE}x{SIZE}, pinned intrinsics): {seconds:.1f} s")
    return result, seconds


def _umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity ``(s, R (3, 3), t (3,))`` minimising ``|s R src + t - dst|^2`` over
    ``(N, 3)`` point pairs (Umeyama 1991)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / (a**2).sum(1).mean()
    return s, R, mu_d - s * R @ mu_s


# ---------------------------------------------------------------- the scene, calibrated


def test_pinned_calibration_recovers_the_cameras(calibrate_scene, pinned):
    root, cameras = calibrate_scene
    result, _ = pinned
    names = [c.name for c in cameras]
    assert len(result.registered) >= 0.9 * VIEWS
    assert sorted(result.registered + result.unregistered) == names
    assert result.model_dir == root / "capture" / "sparse" / "0"
    assert result.num_points > 300
    assert 0 < result.mean_reprojection_px < 1.0
    assert (root / "capture" / "colmap" / "database.db").is_file()

    rec = pycolmap.Reconstruction(str(result.model_dir))
    assert rec.num_cameras() == 1  # single camera, intrinsics untouched by BA (COLMAP pixels)
    cam = next(iter(rec.cameras.values()))
    assert cam.model.name == "PINHOLE"
    fx, fy, cx, cy = _pinned_intrinsics(cameras)
    np.testing.assert_allclose(cam.params, [fx, fy, cx + 0.5, cy + 0.5], rtol=0, atol=1e-9)

    truth = {c.name: c for c in cameras}
    images = [im for im in rec.images.values() if im.has_pose]
    est = np.array([im.projection_center() for im in images])
    true = np.array([truth[im.name].center for im in images])
    s, R, t = _umeyama(est, true)
    scene_size = max(np.linalg.norm(p - q) for p in true for q in true)  # ring diameter
    err = np.linalg.norm(s * est @ R.T + t - true, axis=1)
    assert err.max() < 0.01 * scene_size, (err.max(), scene_size)
    for im in images:  # orientations agree too, in the aligned frame
        R_est = np.asarray(im.cam_from_world().rotation.matrix()) @ R.T
        cos = (np.trace(R_est @ truth[im.name].R.T) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 0.5


def test_written_capture_loads(calibrate_scene, pinned):
    root, cameras = calibrate_scene
    result, _ = pinned
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        capture = load_capture(root / "capture")
    assert [v.camera.name for v in capture.views] == result.registered
    truth = {c.name: c for c in cameras}
    for view in capture.views:
        np.testing.assert_allclose(view.camera.K, truth[view.camera.name].K, atol=1e-9)
        mask = cv2.imread(str(root / "masks" / view.camera.name), cv2.IMREAD_GRAYSCALE) > 127
        np.testing.assert_array_equal(view.mask, mask)
        photo = cv2.imread(str(root / "photos" / view.camera.name))[..., ::-1]
        np.testing.assert_array_equal(view.image, photo)
    assert capture.points is not None and len(capture.points) == result.num_points


def test_focal_is_written_to_every_per_image_camera(tmp_path):
    """--focal with --per-image-camera and mixed sizes: each camera gets the focal
    and its own centre (COLMAP half-pixel convention) as a prior; SfM then fails
    on these blank photos but the database keeps the cameras."""
    images = write_photos(tmp_path / "mixed", [(64, 64), (48, 80), (64, 96)])
    with pytest.raises(GroomfitError, match="registered none.*kept in"):
        calibrate(images, tmp_path / "out", focal=77.0, single_camera=False, progress=False,
                  keep_failed=True)  # fmt: skip
    db = pycolmap.Database.open(str(tmp_path / "out" / "colmap" / "database.db"))
    try:
        cams = sorted(db.read_all_cameras(), key=lambda c: c.width)
    finally:
        db.close()
    assert [(c.width, c.height) for c in cams] == [(64, 64), (80, 48), (96, 64)]
    for c in cams:
        assert c.has_prior_focal_length and c.model.name == "SIMPLE_RADIAL"
        np.testing.assert_allclose(c.params, [77.0, c.width / 2, c.height / 2, 0.0])


def test_parse_intrinsics():
    assert parse_intrinsics("500, 510,319.5,239.5") == (500.0, 510.0, 319.5, 239.5)
    assert parse_intrinsics("500,500,10,10,-0.1") == (500.0, 500.0, 10.0, 10.0, -0.1)


def test_in_place_and_rerun_keep_the_inputs(tmp_path):
    """IMAGES = CAPTURE/images (masks already in CAPTURE/masks) is calibrated in
    place; a rerun over an earlier output replaces only what calibrate wrote
    (the failures keep their files, so that there is an earlier output)."""
    cap = tmp_path / "cap"
    write_photos(cap / "images", SQUARE)
    write_photos(cap / "masks", SQUARE, value=200)
    for _ in range(2):  # the blank photos fail in SfM, after the folder is prepared
        with pytest.raises(GroomfitError, match="registered none"):
            calibrate(cap / "images", cap, progress=False, keep_failed=True)
        assert sorted(p.name for p in (cap / "images").iterdir()) == ["p0.png", "p1.png", "p2.png"]
        assert len(list((cap / "masks").iterdir())) == 3
        assert (cap / "colmap" / "database.db").is_file()
    other = write_photos(tmp_path / "other", SQUARE, value=10)
    with pytest.raises(GroomfitError, match="registered none"):  # earlier output: overwritten
        calibrate(other, cap, masks_dir=cap / "masks", progress=False, keep_failed=True)
    assert cv2.imread(str(cap / "images" / "p0.png"))[0, 0, 0] == 10
    with pytest.raises(GroomfitError, match="lies inside"):
        calibrate(write_photos(cap / "images" / "sub", SQUARE), cap, progress=False)


def test_a_failed_run_removes_what_it_wrote_and_only_that(tmp_path):
    """SfM fails on blank photos: a new output folder is gone again; in a capture
    folder calibrated in place, the photos and masks stay and nothing else is left."""
    images = write_photos(tmp_path / "blank", [(64, 64)] * 3)
    out = tmp_path / "new" / "capture"
    with pytest.raises(GroomfitError, match="registered none.*removed; --keep-failed"):
        calibrate(images, out, progress=False)
    assert not out.exists() and sorted(p.name for p in images.iterdir()) == [
        "p0.png", "p1.png", "p2.png"]  # fmt: skip
    cap = tmp_path / "cap"
    write_photos(cap / "images", [(64, 64)] * 3)
    (cap / "masks").mkdir()
    (cap / "masks" / "p0.png").write_bytes(b"mine")
    (cap / "notes.txt").write_text("mine")
    before = sorted(str(p.relative_to(cap)) for p in cap.rglob("*"))
    with pytest.raises(GroomfitError, match="removed"):
        calibrate(cap / "images", cap, progress=False)
    assert sorted(str(p.relative_to(cap)) for p in cap.rglob("*")) == before
