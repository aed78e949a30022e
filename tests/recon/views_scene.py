"""Shared inputs of the strand-view, per-view-metric, report, objective and
silhouette tests: small cameras, straight polylines, a plane view with its
fitting maps, and a rendered curtain of strands in front of a head."""

import functools

import cv2
import numpy as np
import torch
import trimesh

from recon.camera import Camera, look_at
from recon.capture import View
from recon.project import ViewMaps, orientation_field
from recon.render import RenderConfig, make_scene, render_view


def camera(size=64, f=80.0, eye=(0.0, 0.0, 1.0), target=(0.0, 0.0, 0.0), model="PINHOLE", dist=()):
    R, t = look_at(eye, target)
    K = [[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1]]
    return Camera("cam.png", K, R, t, size, size, model, dist)


def front_camera(size=64, eye=(0.0, 0.0, 0.6), target=(0.0, 0.0, 0.0), f=None):
    """A pinhole camera ``size`` px square, focal ``1.2 size`` unless given."""
    return camera(size, f or size * 1.2, eye, target)


def pinhole_project(points, cam):
    """``(N, 3)`` -> ``(N, 3)`` pixel u, v and depth: the plain pinhole formula,
    the reference the renderer's and rasteriser's projections are tested against."""
    cam_pts = points @ cam.R.T + cam.t
    uv = cam_pts[:, :2] / cam_pts[:, 2:] @ cam.K[:2, :2].T + cam.K[:2, 2]
    return np.concatenate([uv, cam_pts[:, 2:]], 1)


def identity_camera(h=49, w=65, f=50.0):
    """Camera frame = world frame: world +x is image right, +y image down; the
    principal point (32, 24) is a pixel centre."""
    K = [[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]]
    return Camera("id.png", K, np.eye(3), np.zeros(3), h, w)


def line(p0, p1, n=100):
    return np.linspace(np.asarray(p0, float), np.asarray(p1, float), n)


@functools.cache
def curtain_scene():
    """A curtain of wavy strands in front of a small head, rendered in two views,
    plus a third camera looking away from everything: ``(strands (240, 100, 3),
    head mesh, views, orientations)``."""
    rng = np.random.default_rng(0)
    n = 240
    x0 = rng.uniform(-0.09, 0.09, n)
    z0 = 0.12 + rng.uniform(0, 0.02, n)
    s = np.linspace(0, 1, 100)
    phase = rng.uniform(0, 0.3, n)[:, None]  # nearly parallel waves: a coherent field
    strands = np.stack(
        [
            x0[:, None] + 0.012 * np.sin(9 * s + phase),
            0.09 - 0.2 * s + 0 * phase,
            np.broadcast_to(z0[:, None], (n, 100)),
        ],
        axis=-1,
    )
    head = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    size = 96
    cfg = RenderConfig(size=size, supersample=2, noise=0.0)
    sc = make_scene(strands, head, cfg)
    views, orients = [], []
    for i, eye in enumerate([(0.0, 0.0, 0.8), (0.25, 0.1, 0.75), (0.0, 0.0, -0.8)]):
        cam = camera(size=size, f=150.0, eye=eye)
        cam = Camera(f"view_{i}.png", cam.K, cam.R, cam.t, size, size)
        if i < 2:
            r = render_view(sc, cam, view_seed=i)
            views.append(View(cam, r.image, r.mask, cam.stem))
            orients.append((r.orient, r.conf))
        else:  # everything behind this camera; it keeps a (non-empty) mask
            away = Camera(cam.name, cam.K, cam.R, cam.t + np.array([0.0, 0.0, -2.0]), size, size)
            views.append(View(away, views[0].image, views[0].mask, away.stem))
            orients.append(orients[0])
    return strands, head, views, orients


def plane_view(size: int = 64, mask=None):
    """A camera 0.5 m in front of the z = 0 plane (200 px focal: 2.5 mm per
    pixel) and the maps of a hair mask (default the centre square, 8 cm
    wide) measured at 0 degrees."""
    k = [[200.0, 0, (size - 1) / 2], [0, 200.0, (size - 1) / 2], [0, 0, 1]]
    cam = Camera("v.png", np.array(k), np.eye(3), np.array([0.0, 0.0, 0.5]), size, size)
    if mask is None:
        mask = np.zeros((size, size), bool)
        mask[16:48, 16:48] = True
    outside = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    field = orientation_field(np.zeros((size, size)), np.ones((size, size)), mask)
    vv, uu = np.nonzero(mask)
    return ViewMaps(
        camera=cam, field=field, outside=torch.from_numpy(outside.astype(np.float32)),
        mask_pixels=torch.tensor(np.stack([uu, vv], 1), dtype=torch.float32),
        head_depth=torch.full((size, size), float("inf")),
    )  # fmt: skip
