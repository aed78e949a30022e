"""``calibrate`` / ``groomfit calibrate``: SfM with pycolmap on a ray-cast, textured
synthetic scene (a floor, a box and a slab seen from 12 cameras on a ring), pinned
intrinsics, the capture folder it writes, and every bad input."""

from __future__ import annotations

import json
import time
import warnings

import cv2
import numpy as np
import pycolmap
import pytest

from apps.cli import main
from prior import GroomfitError
from recon.calibrate import calibrate, parse_intrinsics
from recon.camera import Camera, look_at
from recon.capture import load_capture
from tests.conftest import run_cli

VIEWS, SIZE = 12, 384
BOX_FACES = range(1, 6)  # quad indices of the box (the "hair" of the masks)

# ---------------------------------------------------------------- the scene


def _texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """``(size, size, 3)`` uint8 random high-frequency texture: noise at three
    scales, discs, rectangles and text."""
    img = np.zeros((size, size, 3), np.float32)
    for cells, amp in ((8, 0.5), (32, 0.35), (128, 0.25)):
        noise = rng.uniform(-1, 1, (cells, cells, 3)).astype(np.float32)
        img += amp * cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
    img = np.clip(127 + 90 * img, 0, 255).astype(np.uint8)

    def colour():
        return tuple(int(v) for v in rng.integers(0, 256, 3))

    for _ in range(60):
        centre = tuple(int(v) for v in rng.integers(0, size, 2))
        cv2.circle(img, centre, int(rng.integers(3, size // 14)), colour(), -1, cv2.LINE_AA)
    for _ in range(25):
        p = rng.integers(0, size, 2)
        q = p + rng.integers(4, size // 8, 2)
        cv2.rectangle(img, tuple(int(v) for v in p), tuple(int(v) for v in q), colour(), -1)
    for _ in range(12):
        org = tuple(int(v) for v in rng.integers(0, size - 20, 2))
        text = "".join(rng.choice(list("ABCDEFGHKMNPRSTXYZ0123456789"), 4))
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, size / 500, colour(), 2, cv2.LINE_AA)
    return img


def _scene_quads(seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Textured rectangles ``(origin (3,), edge u (3,), edge v (3,), texture)`` in
    metres: a 1.2 m floor at y = 0 (index 0), a 0.3 m box on it (1..5), a slab (6)."""
    rng = np.random.default_rng(seed)
    quads = []

    def add(o, u, v, size=512):
        quads.append((np.array(o, float), np.array(u, float), np.array(v, float), _texture(rng, size)))  # fmt: skip

    add((-0.6, 0, -0.6), (1.2, 0, 0), (0, 0, 1.2), 1024)
    a, h = 0.15, 0.3
    add((-a, h, -a), (2 * a, 0, 0), (0, 0, 2 * a))  # top
    add((-a, 0, a), (2 * a, 0, 0), (0, h, 0))  # +z
    add((a, 0, -a), (-2 * a, 0, 0), (0, h, 0))  # -z
    add((a, 0, a), (0, 0, -2 * a), (0, h, 0))  # +x
    add((-a, 0, -a), (0, 0, 2 * a), (0, h, 0))  # -x
    add((0.3, 0, -0.4), (0.2, 0, 0.1), (0, 0.35, 0))  # slab: breaks the box's symmetry
    return quads


def _ring_cameras(views: int, size: int) -> list[Camera]:
    """``views`` pinhole cameras (55 degree fov) 1.1 m from the box, 30 degrees up."""
    f = 0.5 * size / np.tan(np.radians(55.0) / 2)
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    el, target = np.radians(30.0), np.array([0.0, 0.1, 0.0])
    cameras = []
    for i in range(views):
        az = 2 * np.pi * i / views
        eye = target + 1.1 * np.array(
            [np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)]
        )
        R, t = look_at(eye, target)
        cameras.append(Camera(f"view_{i:02d}.png", K, R, t, size, size))
    return cameras


def _render(cam: Camera, quads, supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast the quads: ``(H, W, 3)`` uint8 RGB and ``(H, W)`` int quad index
    (-1 = background) of the nearest hit per pixel (2x2 supersampled colour)."""
    s = supersample
    h, w = cam.height * s, cam.width * s
    K = cam.resized(h, w).K
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    to_world = (np.linalg.inv(K).T @ cam.R).astype(np.float32)
    dirs = to_world.T @ np.stack([xs.ravel(), ys.ravel(), np.ones(h * w, np.float32)])  # (3, P)
    c = cam.center
    out = np.empty((h * w, 3), np.float32)
    out[:] = (90, 110, 130)
    ids = np.full(h * w, -1)
    depth = np.full(h * w, np.inf, np.float32)
    for q, (o, u, v, tex) in enumerate(quads):
        n = np.cross(u, v)
        A = np.stack([n, u / (u @ u), v / (v @ v)]).astype(np.float32) @ dirs  # (3, P)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.float32((o - c) @ n) / A[0]
        a = np.float32((c - o) @ u / (u @ u)) + t * A[1]
        b = np.float32((c - o) @ v / (v @ v)) + t * A[2]
        idx = np.flatnonzero((t > 0) & (t < depth) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1))
        if idx.size == 0:
            continue
        rows = -(-idx.size // 4096)  # cv2.remap maps must be narrower than 32767
        mx = np.zeros(rows * 4096, np.float32)
        my = np.zeros(rows * 4096, np.float32)
        mx[: idx.size] = a[idx] * (tex.shape[1] - 1)
        my[: idx.size] = b[idx] * (tex.shape[0] - 1)
        sampled = cv2.remap(tex, mx.reshape(rows, 4096), my.reshape(rows, 4096), cv2.INTER_LINEAR)
        out[idx] = sampled.reshape(-1, 3)[: idx.size]
        depth[idx] = t[idx]
        ids[idx] = q
    image = cv2.resize(out.reshape(h, w, 3), (cam.width, cam.height), interpolation=cv2.INTER_AREA)
    ids = ids.reshape(h, w)[s // 2 :: s, s // 2 :: s]
    return np.clip(image + 0.5, 0, 255).astype(np.uint8), ids


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """``(root, cameras)``: ``root/photos`` (12 PNGs) and ``root/masks`` (the box)."""
    root = tmp_path_factory.mktemp("calibrate-scene")
    (root / "photos").mkdir()
    (root / "masks").mkdir()
    quads = _scene_quads()
    cameras = _ring_cameras(VIEWS, SIZE)
    for cam in cameras:
        image, ids = _render(cam, quads)
        cv2.imwrite(str(root / "photos" / cam.name), image[..., ::-1])
        mask = np.isin(ids, list(BOX_FACES)).astype(np.uint8) * 255
        cv2.imwrite(str(root / "masks" / cam.name), mask)
    return root, cameras


def _pinned_intrinsics(cameras: list[Camera]) -> tuple[float, float, float, float]:
    K = cameras[0].K
    return (K[0, 0], K[1, 1], K[0, 2], K[1, 2])


@pytest.fixture(scope="module")
def pinned(scene):
    """``(result, seconds)`` of calibrating the scene with its true intrinsics."""
    root, cameras = scene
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


def test_pinned_calibration_recovers_the_cameras(scene, pinned):
    root, cameras = scene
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


def test_written_capture_loads(scene, pinned):
    root, cameras = scene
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


def test_cli_end_to_end_with_unregistrable_photos(scene, tmp_path):
    """Free intrinsics (SIMPLE_RADIAL), --max-image-size, two blank photos among the
    12: 12/14 < 90 % register, so a warning lists the blank ones; rc 0, JSON."""
    root, cameras = scene
    photos, masks = tmp_path / "photos", tmp_path / "masks"
    photos.mkdir()
    masks.mkdir()
    for cam in cameras:
        (photos / cam.name).write_bytes((root / "photos" / cam.name).read_bytes())
        (masks / cam.name).write_bytes((root / "masks" / cam.name).read_bytes())
    for name in ("blank_a.png", "blank_b.png"):
        cv2.imwrite(str(photos / name), np.full((SIZE, SIZE, 3), 128, np.uint8))
        cv2.imwrite(str(masks / name), np.full((SIZE, SIZE), 255, np.uint8))
    out = tmp_path / "capture"
    proc = run_cli(
        "calibrate", str(photos), "-o", str(out), "--masks", str(masks),
        "--max-image-size", "320", "--json",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert set(summary) >= {
        "registered", "unregistered", "num_points", "mean_reprojection_px", "seconds"
    }  # fmt: skip
    assert summary["unregistered"][-2:] == ["blank_a.png", "blank_b.png"]
    assert len(set(summary["registered"]) & {c.name for c in cameras}) >= 0.9 * VIEWS
    assert summary["num_points"] > 300 and 0 < summary["mean_reprojection_px"] < 1.0
    assert summary["seconds"] > 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("groomfit calibrate: warning: ")
    assert "only 12 of 14 photos registered" in lines[0]
    assert "blank_a.png, blank_b.png" in lines[0]
    assert sorted(p.name for p in (out / "images").iterdir()) == sorted(
        p.name for p in photos.iterdir()
    )
    rec = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    cam = next(iter(rec.cameras.values()))
    assert cam.model.name == "SIMPLE_RADIAL" and (cam.width, cam.height) == (SIZE, SIZE)
    np.testing.assert_allclose(cam.params[0], cameras[0].K[0, 0], rtol=0.03)  # focal estimated
    with pytest.warns(UserWarning, match="2 photo"):  # the blank ones have no camera
        capture = load_capture(out)
    assert len(capture.views) == len(summary["registered"])


# ---------------------------------------------------------------- bad input


def _write(folder, sizes, *, garbage: str | None = None, value: int = 100):
    folder.mkdir(parents=True, exist_ok=True)
    for i, (h, w) in enumerate(sizes):
        cv2.imwrite(str(folder / f"p{i}.png"), np.full((h, w, 3), value + i, np.uint8))
    if garbage:
        (folder / garbage).write_bytes(b"not an image at all")
    return folder


def _cli_error(capfd, *args) -> str:
    rc = main(["calibrate", *map(str, args)])
    out, err = capfd.readouterr()
    assert rc == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("groomfit calibrate: error: ")
    return lines[0]


SQUARE = [(64, 64)] * 3


@pytest.mark.parametrize(
    ("setup", "extra", "message"),
    [
        (lambda d: d / "nope", [], "images folder not found"),
        (lambda d: _write(d / "empty", []), [], "no .png, .jpg or .jpeg photos"),
        (lambda d: _write(d / "two", SQUARE[:2]), [], "at least 3"),
        (lambda d: _write(d / "bad", SQUARE, garbage="p9.png"), [], "p9.png: not a readable"),
        (lambda d: _write(d / "sizes", [(64, 64), (64, 80), (64, 64)]), [], "different sizes"),
        (lambda d: _write(d / "i", SQUARE), ["--intrinsics", "50,50,x,31"], "expected numbers"),
        (lambda d: _write(d / "i", SQUARE), ["--intrinsics", "50,50,31"], "expected 4 values"),
        (lambda d: _write(d / "i", SQUARE), ["--intrinsics=-5,5,31,31"], "must be positive"),
        (lambda d: _write(d / "i", SQUARE), ["--intrinsics", "50,50,99,31"], "outside"),
        (
            lambda d: _write(d / "i", SQUARE),
            ["--intrinsics", "50,60,31,31", "--camera-model", "SIMPLE_RADIAL"],
            "has one focal length",
        ),
        (
            lambda d: _write(d / "i", SQUARE),
            ["--intrinsics", "50,50,31,31", "--focal", "50"],
            "not both",
        ),
        (lambda d: _write(d / "i", SQUARE), ["--camera-model", "NOPE"], "unknown camera model"),
        (lambda d: _write(d / "i", SQUARE), ["--matcher", "vocab"], "unknown matcher"),
        (lambda d: _write(d / "i", SQUARE), ["--max-image-size", "10"], "at least 64"),
        (lambda d: _write(d / "i", SQUARE), ["--focal", "-3"], "positive number"),
        (lambda d: _write(d / "i", SQUARE), ["--masks", "{tmp}/nomasks"], "masks folder not found"),
        (
            lambda d: _write(d / "i", SQUARE) and _write(d / "m", SQUARE[:2]) and d / "i",
            ["--masks", "{tmp}/m"],
            "'p2': no mask m/p2.png for i/p2.png",
        ),
        (
            lambda d: _write(d / "i", SQUARE) and _write(d / "m", [*SQUARE, (64, 64)]) and d / "i",
            ["--masks", "{tmp}/m"],
            "'p3': mask m/p3.png has no photo",
        ),
        (
            lambda d: _write(d / "i", SQUARE, garbage="p0.jpg"),
            [],
            "'p0': two photos share the stem: i/p0.jpg and i/p0.png",
        ),
        (
            lambda d: _write(d / "i", SQUARE) and _write(d / "out" / "images", SQUARE) and d / "i",
            [],
            "already has images/",
        ),
        # featureless photos: COLMAP runs and registers nothing
        (lambda d: _write(d / "blank", SQUARE), ["--json"], "SfM registered none of the 3"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, capfd, setup, extra, message):
    images = setup(tmp_path)
    extra = [a.replace("{tmp}", str(tmp_path)) for a in extra]
    line = _cli_error(capfd, images, "-o", tmp_path / "out", *extra)
    assert message in line, line


def test_sfm_failure_without_json_ends_with_the_error(tmp_path, capfd):
    """Progress lines (and COLMAP's warnings) come first; the error is one last line."""
    images = _write(tmp_path / "blank", SQUARE)
    rc = main(["calibrate", str(images), "-o", str(tmp_path / "out")])
    _, err = capfd.readouterr()
    assert rc == 2
    lines = err.strip().splitlines()
    assert lines[0].startswith("calibrate: ")
    assert lines[-1].startswith("groomfit calibrate: error: ")
    assert "more overlap" in lines[-1] and "--max-image-size" in lines[-1]
    assert sum(line.startswith("groomfit calibrate: error") for line in lines) == 1


def test_focal_is_written_to_every_per_image_camera(tmp_path):
    """--focal with --per-image-camera and mixed sizes: each camera gets the focal
    and its own centre (COLMAP half-pixel convention) as a prior; SfM then fails
    on these blank photos but the database keeps the cameras."""
    images = _write(tmp_path / "mixed", [(64, 64), (48, 80), (64, 96)])
    with pytest.raises(GroomfitError, match="registered none"):
        calibrate(images, tmp_path / "out", focal=77.0, single_camera=False, progress=False)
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
    place; a rerun over an earlier output replaces only what calibrate wrote."""
    cap = tmp_path / "cap"
    _write(cap / "images", SQUARE)
    _write(cap / "masks", SQUARE, value=200)
    for _ in range(2):  # the blank photos fail in SfM, after the folder is prepared
        with pytest.raises(GroomfitError, match="registered none"):
            calibrate(cap / "images", cap, progress=False)
        assert sorted(p.name for p in (cap / "images").iterdir()) == ["p0.png", "p1.png", "p2.png"]
        assert len(list((cap / "masks").iterdir())) == 3
        assert (cap / "colmap" / "database.db").is_file()
    other = _write(tmp_path / "other", SQUARE, value=10)
    with pytest.raises(GroomfitError, match="registered none"):  # earlier output: overwritten
        calibrate(other, cap, masks_dir=cap / "masks", progress=False)
    assert cv2.imread(str(cap / "images" / "p0.png"))[0, 0, 0] == 10
    with pytest.raises(GroomfitError, match="lies inside"):
        calibrate(_write(cap / "images" / "sub", SQUARE), cap, progress=False)
