"""A ray-cast, textured synthetic scene for the SfM tests (a floor, a box and a
slab seen from 12 cameras on a ring; the box is the "hair" of the masks), and
blank photos for the bad-input cases."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from recon.camera import Camera, look_at

VIEWS, SIZE = 12, 384
BOX_FACES = range(1, 6)  # quad indices of the box (the "hair" of the masks)


def texture(rng: np.random.Generator, size: int) -> np.ndarray:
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


def scene_quads(seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Textured rectangles ``(origin (3,), edge u (3,), edge v (3,), texture)`` in
    metres: a 1.2 m floor at y = 0 (index 0), a 0.3 m box on it (1..5), a slab (6)."""
    rng = np.random.default_rng(seed)
    quads = []

    def add(o, u, v, size=512):
        quads.append((np.array(o, float), np.array(u, float), np.array(v, float), texture(rng, size)))  # fmt: skip

    add((-0.6, 0, -0.6), (1.2, 0, 0), (0, 0, 1.2), 1024)
    a, h = 0.15, 0.3
    add((-a, h, -a), (2 * a, 0, 0), (0, 0, 2 * a))  # top
    add((-a, 0, a), (2 * a, 0, 0), (0, h, 0))  # +z
    add((a, 0, -a), (-2 * a, 0, 0), (0, h, 0))  # -z
    add((a, 0, a), (0, 0, -2 * a), (0, h, 0))  # +x
    add((-a, 0, -a), (0, 0, 2 * a), (0, h, 0))  # -x
    add((0.3, 0, -0.4), (0.2, 0, 0.1), (0, 0.35, 0))  # slab: breaks the box's symmetry
    return quads


def ring_cameras(views: int, size: int) -> list[Camera]:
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


def render_quads(cam: Camera, quads, supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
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


def build_scene(root: Path) -> list[Camera]:
    """Write ``root/photos`` (12 PNGs) and ``root/masks`` (the box); the cameras."""
    (root / "photos").mkdir()
    (root / "masks").mkdir()
    quads = scene_quads()
    cameras = ring_cameras(VIEWS, SIZE)
    for cam in cameras:
        image, ids = render_quads(cam, quads)
        cv2.imwrite(str(root / "photos" / cam.name), image[..., ::-1])
        mask = np.isin(ids, list(BOX_FACES)).astype(np.uint8) * 255
        cv2.imwrite(str(root / "masks" / cam.name), mask)
    return cameras


def write_photos(folder: Path, sizes, *, garbage: str | None = None, value: int = 100) -> Path:
    """Flat grey photos ``p0.png ...`` of the given ``(H, W)`` sizes in ``folder``,
    plus an unreadable ``garbage`` file; the folder."""
    folder.mkdir(parents=True, exist_ok=True)
    for i, (h, w) in enumerate(sizes):
        cv2.imwrite(str(folder / f"p{i}.png"), np.full((h, w, 3), value + i, np.uint8))
    if garbage:
        (folder / garbage).write_bytes(b"not an image at all")
    return folder


SQUARE = [(64, 64)] * 3
"""Three 64x64 photos."""
