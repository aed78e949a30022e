"""Per-view evaluation of a reconstruction, and its visual HTML report.

A reconstructed groom is judged the way the fit sees it: projected into every
calibrated view and compared with that view's measured 2D orientation map and
hair mask.

* :func:`project_strands` -- strand points to pixels, depth and visibility
  (in front of the camera, inside the image, not behind the head).
* :func:`draw_strands` -- an overlay of the visible strands on a photo.
* :func:`strand_orientation_image` -- the strands' own 2D orientation map: the
  nearest visible segment per pixel (z-buffered with
  :func:`recon.raster.splat_polylines`) and its undirected image angle.
* :func:`view_metrics` -- per view: median orientation error against the
  measured map, and the IoU / coverage / precision of the strands' footprint
  against the hair mask.
* :func:`write_report` -- ``report.html`` + JPEGs under ``report/``: per view
  the overlay, the orientation-error map and the mask comparison; the loss
  curves (inline SVG); a turntable of the groom; the metrics tables.

Conventions (SPEC §2): world points in metres (the capture frame), cameras in
OpenCV convention with pixel centres at integers, orientation theta in
[0, pi) the undirected angle of a strand from image +x towards +y (down): a
horizontal strand is 0, a vertical one pi/2. Images are RGB uint8.

Definitions used by :func:`view_metrics`:

* a point is *visible* when its depth is > 0, its pixel ``(floor(u + 0.5),
  floor(v + 0.5))`` lies in the image and, with a head mesh, it is not more
  than :data:`HEAD_SLACK` x its depth behind the head's depth at that pixel
  (so roots on the scalp count as visible); a segment is drawn when both of
  its end points are visible;
* the *footprint* of the strands is the covered pixels of
  :func:`strand_orientation_image` dilated by a disk of radius
  :func:`footprint_radius` (2 px at 512 px image width, proportional to the
  width), since a rendered strand is about one pixel wide while a photo's hair
  mask is filled;
* orientation error is compared on pixels that are in the mask, covered by a
  strand and measured with ``conf >= confident``.

Speed (2-core CPU): the z-buffer dominates and grows with the total projected
length of the strands, about 0.5 s for 10K long strands at 384² and several
seconds for 150K at 512² per view, which is why :func:`view_metrics` takes
``max_strands`` and :func:`write_report` works on random subsets
(:data:`REPORT_MAP_STRANDS`, :data:`REPORT_OVERLAY_STRANDS`,
:data:`REPORT_TURNTABLE_STRANDS`) at the report's image size.
"""

from __future__ import annotations

import html
import json
import math
import numbers
import os
import re
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import cv2
import numpy as np
import torch

from recon.camera import Camera, look_at
from recon.capture import View
from recon.distortion import project
from recon.orientation import CONFIDENT, angular_error_deg
from recon.raster import rasterize_triangles, splat_polylines

__all__ = [
    "HEAD_SLACK",
    "REPORT_MAP_STRANDS",
    "REPORT_OVERLAY_STRANDS",
    "REPORT_TURNTABLE_STRANDS",
    "ProjectedStrands",
    "draw_strands",
    "footprint",
    "footprint_radius",
    "project_strands",
    "strand_orientation_image",
    "view_metrics",
    "write_report",
]

HEAD_SLACK = 0.003
"""A point hides behind the head when its depth exceeds the head's depth at its
pixel by more than this fraction (0.3 %: 2.5 mm at 85 cm)."""

REPORT_MAP_STRANDS = 8000
"""Strands (a seeded random subset) behind the report's error and mask maps."""
REPORT_OVERLAY_STRANDS = 3000
"""Strands drawn over each photo in the report."""
REPORT_TURNTABLE_STRANDS = 12000
"""Strands drawn in each turntable frame."""

_JPEG_QUALITY = 85
_BACKGROUND = (118, 120, 124)  # turntable backdrop, RGB
_SKIN = np.array([214.0, 172.0, 148.0])  # turntable head, RGB
_HAIR = np.array([104.0, 68.0, 42.0])  # turntable hair base colour, RGB
# mask comparison colours, RGB: strands and mask agree / strands only / mask only
_TP = (70, 200, 90)
_FP = (235, 70, 60)
_FN = (60, 130, 245)
_UNMEASURED = np.array([150.0, 150.0, 150.0])  # error map: in the mask, not compared


# ----------------------------------------------------------------------------- projection


@dataclass
class ProjectedStrands:
    """Strands seen from one camera.

    Attributes:
        uv: ``(N, L, 2)`` float32 pixels (u right, v down; centres at integers).
        depth: ``(N, L)`` float32 depth along the optical axis (world units);
            <= 0 behind the camera.
        visible: ``(N, L)`` bool: in front, inside the image, not behind the head.
    """

    uv: np.ndarray
    depth: np.ndarray
    visible: np.ndarray

    def __post_init__(self) -> None:
        uv, depth, vis = np.asarray(self.uv), np.asarray(self.depth), np.asarray(self.visible)
        if uv.ndim != 3 or uv.shape[-1] != 2 or depth.shape != uv.shape[:2]:
            raise ValueError(
                f"expected uv (N, L, 2) and depth (N, L), got {uv.shape} and {depth.shape}"
            )
        if vis.shape != depth.shape:
            raise ValueError(f"visible must be {depth.shape}, got {vis.shape}")
        self.uv, self.depth, self.visible = uv, depth, vis.astype(bool, copy=False)

    def __len__(self) -> int:
        return len(self.uv)

    def subset(self, index) -> ProjectedStrands:
        """The strands ``index`` (an index array or a boolean mask)."""
        return ProjectedStrands(self.uv[index], self.depth[index], self.visible[index])


def _as_strands(strands) -> np.ndarray:
    """``(N, L >= 2, 3)`` float32 numpy points from numpy or torch input."""
    if isinstance(strands, torch.Tensor):
        strands = strands.detach().cpu().numpy()
    pts = np.asarray(strands)
    if pts.ndim != 3 or pts.shape[-1] != 3 or pts.shape[1] < 2:
        raise ValueError(f"strands must be (N, L >= 2, 3), got {pts.shape}")
    if pts.dtype.kind not in "fiu":
        raise ValueError(f"strands must be numeric, got {pts.dtype}")
    return np.ascontiguousarray(pts, dtype=np.float32)


def _head_arrays(head_mesh) -> tuple[np.ndarray, np.ndarray]:
    verts = np.asarray(head_mesh.vertices, dtype=np.float64)
    faces = np.asarray(head_mesh.faces, dtype=np.int64)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(
            f"head_mesh must have vertices (V, 3) and faces (F, 3), got {verts.shape}, "
            f"{faces.shape}"
        )
    return verts, faces


def _head_buffer(head_mesh, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Depth ``(H, W)`` (inf where empty) and face index ``(H, W)`` (-1) of the head."""
    verts, faces = _head_arrays(head_mesh)
    with torch.no_grad():
        uv, z = project(torch.from_numpy(verts), camera)
    uvz = torch.cat([uv, z[:, None]], dim=1)
    closed = bool(getattr(head_mesh, "is_volume", False))
    depth, face, _ = rasterize_triangles(
        uvz, torch.from_numpy(faces), camera.height, camera.width, cull_backfaces=closed
    )
    return depth.numpy(), face.numpy()


def _project(pts: np.ndarray, camera: Camera, head_depth: np.ndarray | None) -> ProjectedStrands:
    with torch.no_grad():
        uv, z = project(torch.from_numpy(pts), camera)
    uv, z = uv.numpy(), z.numpy()
    h, w = camera.height, camera.width
    px = np.floor(uv[..., 0] + 0.5)
    py = np.floor(uv[..., 1] + 0.5)
    visible = (z > 0) & np.isfinite(z) & (px >= 0) & (px < w) & (py >= 0) & (py < h)
    if head_depth is not None and visible.any():
        iy, ix = py[visible].astype(np.int64), px[visible].astype(np.int64)
        behind = z[visible] > head_depth[iy, ix] * (1 + HEAD_SLACK)
        visible[visible] = ~behind
    return ProjectedStrands(uv, z, visible)


def project_strands(strands: np.ndarray, camera: Camera, head_mesh=None) -> ProjectedStrands:
    """Project strands into one camera, with per-point visibility.

    Args:
        strands: ``(N, L, 3)`` world (capture-frame) points, metres; numpy or torch.
        camera: the view (any model :func:`recon.distortion.project` supports).
        head_mesh: optional ``trimesh.Trimesh`` (anything with ``vertices (V, 3)``
            and ``faces (F, 3)``) in the same frame; points behind it are hidden.

    Returns:
        :class:`ProjectedStrands` with ``uv (N, L, 2)`` pixels, ``depth (N, L)``
        and ``visible (N, L)``.
    """
    pts = _as_strands(strands)
    head_depth = None if head_mesh is None else _head_buffer(head_mesh, camera)[0]
    return _project(pts, camera, head_depth)


def _visible_segments(proj: ProjectedStrands) -> np.ndarray:
    """``(N, L-1)`` bool: both end points visible."""
    return proj.visible[:, :-1] & proj.visible[:, 1:]


# ----------------------------------------------------------------------------- drawing


def _index_colours(n: int) -> np.ndarray:
    """``(n, 3)`` RGB: well-spread hues by strand index (golden-ratio steps)."""
    if n == 0:
        return np.zeros((0, 3))
    hue = np.round((np.arange(n) * 0.6180339887 % 1.0) * 179).astype(np.uint8)
    hsv = np.stack([hue, np.full(n, 190, np.uint8), np.full(n, 255, np.uint8)], axis=1)
    return cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0].astype(np.float64)


def _colormap(values: np.ndarray, cmap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """``(...,) `` values in [0, 1] -> ``(..., 3)`` RGB uint8 through an OpenCV colour map."""
    v = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64)), 0.0, 1.0)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cmap)[:, 0, ::-1]
    return lut[np.round(v * 255).astype(np.int64)]


def _strand_depth(proj: ProjectedStrands) -> np.ndarray:
    """``(N,)`` mean depth of each strand's visible points (inf when none)."""
    vis = proj.visible
    count = vis.sum(1)
    total = np.where(vis, proj.depth, 0.0).sum(1)
    return np.where(count > 0, total / np.maximum(count, 1), np.inf)


def _strand_colours(color, proj: ProjectedStrands, depth: np.ndarray) -> np.ndarray:
    n = len(proj)
    if color is None:
        return _index_colours(n)
    if isinstance(color, str):
        if color != "depth":
            raise ValueError(f"color must be None, 'depth', an RGB triple or (N, 3), got {color!r}")
        finite = np.isfinite(depth)
        if not finite.any():
            return np.zeros((n, 3))
        lo, hi = depth[finite].min(), depth[finite].max()
        near = 1.0 - (depth - lo) / max(hi - lo, 1e-12)  # 1 = nearest
        return _colormap(near).astype(np.float64)
    c = np.asarray(color, dtype=np.float64)
    if c.shape == (3,):
        return np.broadcast_to(c, (n, 3))
    if c.shape == (n, 3):
        return c
    raise ValueError(f"color must be an RGB triple or ({n}, 3), got shape {c.shape}")


def draw_strands(
    image: np.ndarray,
    proj: ProjectedStrands,
    color=None,
    thickness: int = 1,
    max_strands: int = 4000,
    seed: int = 0,
) -> np.ndarray:
    """Draw the visible parts of projected strands over an image.

    Strands with a visible segment are drawn far to near (painter's order by
    the mean depth of their visible points) as antialiased polylines of their
    runs of visible segments; at most ``max_strands`` of them, a seeded random
    subset.

    Args:
        image: ``(H, W, 3)`` uint8 RGB; not modified.
        proj: the strands in this image's camera.
        color: None (a hue per strand index), ``"depth"`` (a colour map, near
            = warm), one RGB triple, or ``(N, 3)`` RGB per strand (0..255).
        thickness: line width in pixels.
        max_strands: most strands drawn.
        seed: picks the subset.

    Returns:
        ``(H, W, 3)`` uint8 RGB, a new array.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8, got {img.dtype} {img.shape}")
    if not isinstance(thickness, numbers.Integral) or thickness < 1:
        raise ValueError(f"thickness must be an integer >= 1, got {thickness!r}")
    out = np.ascontiguousarray(img).copy()
    depth = _strand_depth(proj)
    colours = _strand_colours(color, proj, depth)
    seg = _visible_segments(proj)
    drawn = np.flatnonzero(seg.any(1))
    if len(drawn) > max_strands:
        rng = np.random.default_rng(seed)
        drawn = np.sort(rng.choice(drawn, size=max(int(max_strands), 0), replace=False))
    drawn = drawn[np.argsort(-depth[drawn], kind="stable")]  # far first
    fixed = np.round(proj.uv * 16).astype(np.int32)  # 4 fractional bits (shift=4)
    for i in drawn:
        row = seg[i]
        if row.all():
            runs = [fixed[i]]
        else:
            edges = np.diff(np.concatenate([[0], row.astype(np.int8), [0]]))
            starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
            runs = [fixed[i, a : b + 1] for a, b in zip(starts, stops, strict=True)]
        c = colours[i]
        cv2.polylines(
            out, runs, False, (float(c[0]), float(c[1]), float(c[2])), int(thickness),
            cv2.LINE_AA, 4,
        )  # fmt: skip
    return out


# ----------------------------------------------------------------------------- orientation image


def strand_orientation_image(
    proj: ProjectedStrands, height: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """The strands' 2D orientation map.

    Visible segments are z-buffered as 1-pixel lines
    (:func:`recon.raster.splat_polylines`: samples at most 0.8 px apart, the
    nearest sample per pixel wins); each covered pixel takes the image angle of
    its winning segment, ``atan2(dv, du)`` folded into [0, pi).

    Args:
        proj: the strands in a camera of this size.
        height, width: image size in pixels.

    Returns:
        ``theta (H, W)`` float32 radians in [0, pi), NaN where no strand is
        drawn, and ``coverage (H, W)`` bool.
    """
    if height < 1 or width < 1:
        raise ValueError(f"bad image size {height}x{width}")
    n, length = proj.depth.shape
    theta = np.full((height, width), np.nan, dtype=np.float32)
    if n == 0 or length < 2:
        return theta, np.zeros((height, width), bool)
    uvz = np.concatenate([proj.uv, proj.depth[..., None]], axis=-1).astype(np.float32)
    uvz[~proj.visible] = np.nan  # segments touching a hidden point are dropped
    win = splat_polylines(torch.from_numpy(uvz), int(height), int(width)).numpy()
    coverage = win >= 0
    seg = win[coverage] // 256
    si, sj = seg // (length - 1), seg % (length - 1)
    d = proj.uv[si, sj + 1].astype(np.float64) - proj.uv[si, sj]
    angle = np.remainder(np.arctan2(d[:, 1], d[:, 0]), np.pi)
    angle[angle >= np.pi] = 0.0  # remainder can round up to pi
    theta[coverage] = angle
    return theta, coverage


def footprint_radius(width: int) -> int:
    """Dilation radius (pixels) of the strands' footprint: 2 px per 512 px of width."""
    return max(1, round(2 * width / 512))


def footprint(coverage: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: ``coverage`` dilated by a disk of :func:`footprint_radius`."""
    cov = np.asarray(coverage, dtype=bool)
    r = footprint_radius(cov.shape[1])
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(cov.astype(np.uint8), disk) > 0


# ----------------------------------------------------------------------------- metrics


def _ratio(num: int, den: int) -> float | None:
    return float(num / den) if den > 0 else None


def _compare(theta_s, coverage, theta_m, conf, mask, confident: float) -> dict:
    """The per-view numbers and maps of one comparison (all ``(H, W)``)."""
    foot = footprint(coverage)
    measured = mask & coverage & (conf >= confident) & np.isfinite(theta_m)
    err = np.full(mask.shape, np.nan)
    err[measured] = angular_error_deg(theta_s[measured], theta_m[measured])
    inter = int((foot & mask).sum())
    union = int((foot | mask).sum())
    return {
        "orientation_error_deg": float(np.median(err[measured])) if measured.any() else None,
        "orientation_pixels": int(measured.sum()),
        "mask_iou": _ratio(inter, union),
        "coverage": _ratio(inter, int(mask.sum())),
        "precision": _ratio(inter, int(foot.sum())),
        "_error": err,
        "_footprint": foot,
    }


def _check_view_inputs(views, orientations) -> None:
    if len(views) != len(orientations):
        raise ValueError(f"{len(views)} views but {len(orientations)} orientation maps")
    for view, item in zip(views, orientations, strict=True):
        h, w = view.camera.height, view.camera.width
        if len(item) != 2:
            raise ValueError(f"view {view.stem!r}: orientations must be (theta, conf) pairs")
        for name, a in zip(("theta", "conf"), item, strict=True):
            if np.shape(a) != (h, w):
                raise ValueError(
                    f"view {view.stem!r}: {name} is {np.shape(a)}, the camera is {(h, w)}"
                )
        if np.shape(view.mask) != (h, w):
            raise ValueError(f"view {view.stem!r}: mask is {np.shape(view.mask)}, not {(h, w)}")
        if np.shape(view.image) != (h, w, 3):
            raise ValueError(
                f"view {view.stem!r}: image is {np.shape(view.image)}, not {(h, w, 3)}"
            )


def _numpy(a) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().numpy()
    return np.asarray(a)


def _subsample(n: int, k: int | None, seed: int) -> np.ndarray:
    """Sorted indices of at most ``k`` of ``n`` items (all when ``k`` is None)."""
    if k is None or n <= k:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=int(k), replace=False))


def view_metrics(
    strands: np.ndarray,
    views: Sequence[View],
    orientations: Sequence[tuple[np.ndarray, np.ndarray]],
    head_mesh=None,
    confident: float = CONFIDENT,
    *,
    max_strands: int | None = None,
    seed: int = 0,
) -> list[dict]:
    """How well the strands explain every view.

    Args:
        strands: ``(N, L, 3)`` world points, metres.
        views: the calibrated views (:class:`recon.capture.View`: camera,
            image, hair mask, stem).
        orientations: per view ``(theta (H, W), conf (H, W))`` as made by
            :func:`recon.orientation.orientation_maps` / ``load_orientation``
            (theta radians, NaN outside the mask).
        head_mesh: optional head mesh in the same frame (hides strands behind it).
        confident: confidence threshold of the compared pixels.
        max_strands: evaluate a seeded random subset of at most this many
            strands (None: all; 150K strands cost several seconds per 512² view).
        seed: picks the subset.

    Returns:
        One dict per view: ``view`` (stem), ``orientation_error_deg`` (median
        undirected angle, degrees, between the strands' and the measured
        orientation over pixels in the mask, covered by a strand and with
        ``conf >= confident``; None when there are none), ``orientation_pixels``
        (their number), ``mask_iou``, ``coverage`` (fraction of the mask in the
        footprint) and ``precision`` (fraction of the footprint in the mask);
        the ratios are None when undefined (empty mask or footprint). None is
        JSON's null.
    """
    pts = _as_strands(strands)
    _check_view_inputs(views, orientations)
    pts = pts[_subsample(len(pts), max_strands, seed)]
    out = []
    for view, (theta_m, conf) in zip(views, orientations, strict=True):
        cam = view.camera
        proj = project_strands(pts, cam, head_mesh)
        theta_s, coverage = strand_orientation_image(proj, cam.height, cam.width)
        row = _compare(
            theta_s,
            coverage,
            _numpy(theta_m).astype(np.float64),
            np.nan_to_num(_numpy(conf).astype(np.float64)),
            np.asarray(view.mask, dtype=bool),
            confident,
        )
        out.append({"view": view.stem} | {k: v for k, v in row.items() if not k.startswith("_")})
    return out


# ----------------------------------------------------------------------------- report images


def _report_size(h: int, w: int, max_size: int) -> tuple[int, int]:
    s = min(1.0, max_size / max(h, w))
    return max(1, round(h * s)), max(1, round(w * s))


def _nearest(a: np.ndarray, h: int, w: int) -> np.ndarray:
    if a.shape == (h, w):
        return a
    return cv2.resize(a, (w, h), interpolation=cv2.INTER_NEAREST_EXACT)


def _error_image(photo: np.ndarray, mask: np.ndarray, err: np.ndarray) -> np.ndarray:
    """Angle error 0..90 deg (turbo) over the dimmed photo; grey where in the
    mask but not compared."""
    out = photo.astype(np.float64) * 0.35
    measured = np.isfinite(err)
    grey = mask & ~measured
    out[grey] = 0.4 * out[grey] + 0.6 * _UNMEASURED
    out[measured] = _colormap(err[measured] / 90.0)
    return np.clip(out, 0, 255).astype(np.uint8)


def _mask_image(photo: np.ndarray, mask: np.ndarray, foot: np.ndarray) -> np.ndarray:
    """Agreement of the hair mask and the strands' footprint over the dimmed photo."""
    out = photo.astype(np.float64) * 0.35
    for sel, colour in ((mask & foot, _TP), (foot & ~mask, _FP), (mask & ~foot, _FN)):
        out[sel] = 0.25 * out[sel] + 0.75 * np.asarray(colour, dtype=np.float64)
    return np.clip(out, 0, 255).astype(np.uint8)


def _write_jpeg(path: Path, rgb: np.ndarray) -> None:
    ok = cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]),
                     [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY])  # fmt: skip
    if not ok:
        raise OSError(f"cannot write {path}")


def _safe_name(stem: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", stem)[:80] or "view"


def _world_up(views: Sequence[View]) -> np.ndarray:
    """The capture's up direction: the mean of the cameras' image-up axes."""
    up = np.zeros(3)
    for v in views:
        up -= v.camera.R[1]  # image +y is down
    n = np.linalg.norm(up)
    return up / n if n > 1e-6 else np.array([0.0, 1.0, 0.0])


def _turntable_cameras(pts: np.ndarray, views: Sequence[View], frames: int, size: int):
    """Pinhole cameras orbiting the groom's centre about the capture's up axis,
    10 deg above the horizon, the first one on the side of the first view."""
    flat = pts.reshape(-1, 3).astype(np.float64)
    flat = flat[np.isfinite(flat).all(1)]
    if len(flat) == 0:
        flat = np.zeros((1, 3))
    lo, hi = np.percentile(flat, 1, axis=0), np.percentile(flat, 99, axis=0)
    centre = (lo + hi) / 2
    radius = max(float(np.percentile(np.linalg.norm(flat - centre, axis=1), 99)), 1e-3)
    up = _world_up(views)
    front = (views[0].camera.center - centre) if views else np.array([0.0, 0.0, 1.0])
    front = front - up * (front @ up)
    if np.linalg.norm(front) < 1e-9:
        front = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 0.0, 1.0])
    front /= np.linalg.norm(front)
    side = np.cross(up, front)
    fov = np.radians(30.0)
    f = 0.5 * size / np.tan(fov / 2)
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    distance = 1.12 * radius / np.sin(fov / 2)
    el = np.radians(10.0)
    cams = []
    for k in range(frames):
        az = 2 * np.pi * k / frames
        d = np.cos(az) * front + np.sin(az) * side
        eye = centre + distance * (np.cos(el) * d + np.sin(el) * up)
        R, t = look_at(eye, centre, up)
        cams.append(Camera(f"turntable_{k:02d}.jpg", K, R, t, size, size))
    return cams


def _turntable_frame(pts: np.ndarray, colours: np.ndarray, camera: Camera, head_mesh):
    """The groom (and head) from ``camera`` on a grey backdrop, RGB uint8."""
    h, w = camera.height, camera.width
    rows = np.linspace(1.08, 0.9, h)[:, None, None]
    img = np.asarray(_BACKGROUND, dtype=np.float64)[None, None] * rows * np.ones((1, w, 1))
    head_depth = None
    if head_mesh is not None:
        head_depth, face = _head_buffer(head_mesh, camera)
        hit = face >= 0
        if hit.any():
            normals = np.asarray(head_mesh.face_normals, dtype=np.float64)[face[hit]]
            # a light above and behind the camera
            light = -camera.R[2] - 0.6 * camera.R[1] + 0.3 * camera.R[0]
            lam = np.clip(normals @ (light / np.linalg.norm(light)), 0.0, 1.0)
            img[hit] = _SKIN * (0.4 + 0.6 * lam)[:, None]
    proj = _project(pts, camera, head_depth)
    depth = _strand_depth(proj)
    finite = np.isfinite(depth)
    shade = np.ones(len(pts))
    if finite.any():
        lo, hi = depth[finite].min(), depth[finite].max()
        shade = np.where(finite, 1.2 - 0.6 * (depth - lo) / max(hi - lo, 1e-12), 1.0)
    img = np.clip(img, 0, 255).astype(np.uint8)
    return draw_strands(img, proj, color=np.clip(colours * shade[:, None], 0, 255),
                        max_strands=len(pts))  # fmt: skip


# ----------------------------------------------------------------------------- loss curves (SVG)

_STAGE_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2")


def _nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    span = hi - lo
    if span <= 0:
        return [lo]
    raw = span / count
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def _tick_label(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    return f"{v:.0e}" if a >= 1e4 or a < 1e-2 else f"{v:.4g}"


def _loss_svg(history: Mapping[str, Sequence[float]], width: int = 720, height: int = 300):
    """Inline SVG of the loss curves, the stages one after another along the
    iteration axis, or None when there is nothing to plot."""
    stages = []
    for name, values in history.items():
        if isinstance(values, torch.Tensor):
            values = values.detach().cpu().numpy()
        if not isinstance(values, np.ndarray):
            values = [np.nan if x is None else x for x in values]
        v = np.asarray(values, dtype=np.float64)
        if v.ndim != 1:
            raise ValueError(f"history[{name!r}] must be a list of numbers, got shape {v.shape}")
        stages.append((str(name), v))
    finite = [v[np.isfinite(v)] for _, v in stages]
    allv = np.concatenate(finite) if finite else np.zeros(0)
    if allv.size == 0:
        return None
    log = bool((allv > 0).all() and allv.max() > 10 * allv.min())

    def fy(v):
        return np.log10(v) if log else v

    ylo, yhi = float(fy(allv).min()), float(fy(allv).max())
    if log:
        ylo, yhi = math.floor(ylo), math.ceil(yhi)
    elif yhi - ylo < 1e-12 * max(1.0, abs(yhi)):
        ylo, yhi = ylo - 0.5 * max(abs(ylo), 1.0), yhi + 0.5 * max(abs(yhi), 1.0)
    else:
        pad = 0.05 * (yhi - ylo)
        ylo, yhi = ylo - pad, yhi + pad
    total = max(sum(len(v) for _, v in stages), 2)
    left, right, top, bottom = 72, 16, 14, 44
    pw, ph = width - left - right, height - top - bottom

    def sx(i):
        return left + pw * i / (total - 1)

    def sy(y):
        return top + ph * (1 - (y - ylo) / (yhi - ylo))

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" class="loss" font-family="sans-serif" font-size="11">',
        f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="#fff" stroke="#999"/>',
    ]
    ticks = [float(k) for k in range(int(ylo), int(yhi) + 1)] if log else _nice_ticks(ylo, yhi)
    for t in ticks:
        y = sy(t)
        label = f"1e{int(t)}" if log else _tick_label(t)
        parts.append(f'<line x1="{left}" x2="{left + pw}" y1="{y:.1f}" y2="{y:.1f}" '
                     'stroke="#e4e4e4"/>')  # fmt: skip
        parts.append(f'<text x="{left - 5}" y="{y + 4:.1f}" text-anchor="end">{label}</text>')
    for t in _nice_ticks(0, total - 1, 6):
        x = sx(t)
        parts.append(f'<text x="{x:.1f}" y="{top + ph + 15}" text-anchor="middle">{int(t)}</text>')
    parts.append(f'<text x="{left + pw / 2}" y="{height - 6}" text-anchor="middle">'
                 "iteration (stages in order)</text>")  # fmt: skip
    ylabel = "total loss" + (" (log scale)" if log else "")
    parts.append(f'<text transform="translate(14 {top + ph / 2}) rotate(-90)" '
                 f'text-anchor="middle">{ylabel}</text>')  # fmt: skip
    offset = 0
    legend_y = top + 14
    for k, (name, v) in enumerate(stages):
        colour = _STAGE_COLOURS[k % len(_STAGE_COLOURS)]
        if offset > 0:
            x = sx(offset - 0.5)
            parts.append(f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{top}" y2="{top + ph}" '
                         'stroke="#bbb" stroke-dasharray="4 3"/>')  # fmt: skip
        idx = np.arange(len(v))
        ok = np.isfinite(v) & ((v > 0) if log else True)
        idx = idx[ok]
        if len(idx) > 1500:  # plenty for 720 px
            idx = np.unique(np.concatenate([idx[:: len(idx) // 1000 + 1], idx[-1:]]))
        coords = " ".join(f"{sx(offset + i):.1f},{sy(fy(v[i])):.1f}" for i in idx)
        if len(idx):
            parts.append(f'<polyline fill="none" stroke="{colour}" stroke-width="1.5" '
                         f'points="{coords}"><title>{html.escape(name)}</title></polyline>')  # fmt: skip
            if len(idx) == 1:
                x, y = coords.split(",")
                parts.append(f'<circle cx="{x}" cy="{y}" r="2.5" fill="{colour}"/>')
        label = f"{html.escape(name)} ({len(v)} it.)"
        parts.append(f'<rect x="{left + pw - 150}" y="{legend_y - 8}" width="10" height="10" '
                     f'fill="{colour}"/>')  # fmt: skip
        parts.append(f'<text x="{left + pw - 135}" y="{legend_y + 1}">{label}</text>')
        legend_y += 15
        offset += len(v)
    parts.append("</svg>")
    return "\n".join(parts)


# ----------------------------------------------------------------------------- HTML

_VIEW_COLUMNS = {
    "view": "view",
    "orientation_error_deg": "orientation error (°)",
    "orientation_pixels": "compared px",
    "mask_iou": "mask IoU",
    "coverage": "coverage",
    "precision": "precision",
}


def _is_missing(v) -> bool:
    return v is None or (isinstance(v, numbers.Real) and not math.isfinite(float(v)))


def _fmt(v) -> str:
    """A table cell: numbers with 4 significant digits, '–' for None / NaN."""
    if isinstance(v, torch.Tensor):
        v = v.detach().cpu().numpy()
    if isinstance(v, np.ndarray | np.generic):
        v = v.tolist()  # plain Python numbers and lists
    if _is_missing(v):
        return "–"
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        f = float(v)
        if f == 0:
            return "0"
        return f"{f:.3g}" if abs(f) >= 1e6 or abs(f) < 1e-3 else f"{f:.4g}"
    if isinstance(v, Sequence) and not isinstance(v, str) and len(v) <= 12:
        if all(isinstance(x, numbers.Number) or x is None for x in v):
            return ", ".join(_fmt(x) for x in v)
    if isinstance(v, str):
        return html.escape(v)
    text = json.dumps(v, default=str)
    return html.escape(text if len(text) <= 200 else text[:197] + "...")


def _flatten(prefix: str, d: Mapping) -> list[tuple[str, object]]:
    rows = []
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            rows += _flatten(key, v)
        else:
            rows.append((key, v))
    return rows


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], cls: str = "") -> str:
    head = "".join(f"<th>{h}</th>" for h in header)
    body = "\n".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    c = f' class="{cls}"' if cls else ""
    return f"<table{c}><thead><tr>{head}</tr></thead><tbody>\n{body}\n</tbody></table>"


def _metrics_html(metrics: Mapping) -> str:
    """Top-level scalars as one key/value table, dicts of dicts (e.g. stages)
    as a table each, other nested dicts flattened with dotted keys."""
    scalars, tables = [], []
    for key, value in metrics.items():
        if key == "views":
            continue
        if (
            isinstance(value, Mapping)
            and value
            and all(isinstance(x, Mapping) for x in value.values())
        ):
            cols: list[str] = []
            for inner in value.values():
                cols += [c for c in inner if c not in cols]
            rows = []
            for name, inner in value.items():
                flat = dict(_flatten("", inner))
                rows.append([html.escape(str(name))] + [_fmt(flat.get(c)) for c in cols])
            cols_flat = [html.escape(str(c)) for c in cols]
            tables.append(f"<h3>{html.escape(str(key))}</h3>"
                          + _table([html.escape(str(key))] + cols_flat, rows))  # fmt: skip
        elif isinstance(value, Mapping):
            scalars += _flatten(str(key), value)
        else:
            scalars.append((str(key), value))
    out = []
    if scalars:
        out.append(_table(["metric", "value"], [[html.escape(k), _fmt(v)] for k, v in scalars]))
    return "\n".join(out + tables)


def _views_table(rows: Sequence[Mapping]) -> str:
    cols: list[str] = ["view"]
    for r in rows:
        cols += [c for c in r if c not in cols]
    body = [[_fmt(r.get(c)) for c in cols] for r in rows]
    median = ["<b>median</b>"]
    for c in cols[1:]:
        vals = [r.get(c) for r in rows]
        nums = [float(v) for v in vals if isinstance(v, numbers.Real) and not _is_missing(v)
                and not isinstance(v, bool)]  # fmt: skip
        median.append(f"<b>{_fmt(float(np.median(nums)))}</b>" if nums else "–")
    header = [html.escape(_VIEW_COLUMNS.get(c, c)) for c in cols]
    return _table(header, body + ([median] if len(rows) > 1 else []), cls="views")


def _gradient_css() -> str:
    stops = _colormap(np.linspace(0, 1, 7))
    return ", ".join(f"rgb({r},{g},{b})" for r, g, b in stops)


_CSS = """
body { font-family: sans-serif; margin: 24px; color: #222; background: #fafafa; }
h1 { margin-bottom: 4px; } h2 { margin-top: 32px; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 8px 0 16px; font-size: 13px; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: right; }
th { background: #eee; } td:first-child, th:first-child { text-align: left; }
.view { display: inline-block; margin: 0 12px 18px 0; vertical-align: top; }
.view img, .turntable img { display: inline-block; margin-right: 4px; }
.caption { font-size: 13px; margin: 2px 0 4px; }
.legend { font-size: 13px; margin: 6px 0; }
.swatch { display: inline-block; width: 12px; height: 12px; margin: 0 4px 0 12px;
          vertical-align: middle; }
.bar { display: inline-block; width: 180px; height: 12px; vertical-align: middle;
       margin: 0 6px; }
.note { color: #666; font-size: 13px; }
"""


def _img(rel: str, alt: str, h: int, w: int) -> str:
    return (f'<img src="{quote(rel)}" alt="{html.escape(alt)}" width="{w}" height="{h}" '
            'loading="lazy">')  # fmt: skip


def _html_page(title, summary, metrics_html, views_html, svg, turntable, view_blocks) -> str:
    swatch = '<span class="swatch" style="background: rgb({},{},{})"></span>'
    legend = (
        '<div class="legend">orientation error: 0°<span class="bar" style="background: '
        f'linear-gradient(to right, {_gradient_css()})"></span>90°'
        + swatch.format(*_UNMEASURED.astype(int)) + "in the mask, not compared"
        + " &nbsp; mask: " + swatch.format(*_TP) + "strands and mask"
        + swatch.format(*_FP) + "strands only" + swatch.format(*_FN) + "mask only</div>"
    )  # fmt: skip
    curves = svg if svg else '<p class="note">no loss history</p>'
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{html.escape(title)}</title>
<style>{_CSS}</style>
</head>
<body>
<h1>{html.escape(title)}</h1>
<p class="note">{summary}</p>
<h2>Metrics</h2>
{metrics_html or '<p class="note">no summary metrics</p>'}
<h2>Per view</h2>
{views_html or '<p class="note">no per-view metrics</p>'}
<h2>Loss curves</h2>
{curves}
<h2>Turntable</h2>
<div class="turntable">{turntable or '<p class="note">no turntable</p>'}</div>
<h2>Views</h2>
<p class="note">Each view: the photo with the projected strands; the strands' orientation
against the measured orientation map; the strands' footprint against the hair mask.</p>
{legend}
{view_blocks or '<p class="note">no views</p>'}
</body>
</html>
"""


def _replace_dir(new: Path, target: Path, trash: Path) -> None:
    """Move ``new`` to ``target``, moving an existing ``target`` to ``trash`` first."""
    if target.exists() or target.is_symlink():
        os.replace(target, trash)
    os.replace(new, target)


def write_report(
    out_dir,
    *,
    views: Sequence[View],
    strands: np.ndarray,
    orientations: Sequence[tuple[np.ndarray, np.ndarray]],
    metrics: dict,
    history: dict[str, list[float]],
    head_mesh=None,
    title: str = "groomfit reconstruction",
    turntable_frames: int = 8,
    max_size: int = 384,
) -> Path:
    """Write the visual report of a reconstruction.

    Writes ``out_dir/report.html`` and its JPEGs under ``out_dir/report/``
    (long side <= ``max_size``): per view the photo with the projected strands
    (:data:`REPORT_OVERLAY_STRANDS`), the per-pixel orientation error and the
    mask comparison (both from :data:`REPORT_MAP_STRANDS` strands at the
    report's size), ``turntable_frames`` frames of the groom alone (and the
    head) orbiting its centre (:data:`REPORT_TURNTABLE_STRANDS`), the loss
    curves as inline SVG, and the metrics tables (``metrics["views"]``, a list
    of :func:`view_metrics` rows, if present; every other entry as a scalar,
    a flattened dict, or a table for a dict of dicts such as
    ``metrics["stages"] = {name: {"seconds": s, "loss": x}}``). The page is
    self-contained (relative image paths, no scripts); the new report replaces
    an old one only once it is complete.

    Args:
        out_dir: output folder (created).
        views: the calibrated views.
        strands: ``(N, L, 3)`` world points, metres.
        orientations: per view ``(theta (H, W), conf (H, W))``.
        metrics: the reconstruction's numbers (JSON-like; None/NaN allowed).
        history: stage name -> per-iteration total loss (may be empty).
        head_mesh: optional head mesh in the capture frame.
        title: page title.
        turntable_frames: number of turntable frames (0: none).
        max_size: longest side of the report's images, pixels.

    Returns:
        the path of ``report.html``.
    """
    pts = _as_strands(strands)
    _check_view_inputs(views, orientations)
    if not isinstance(metrics, Mapping):
        raise ValueError(f"metrics must be a dict, got {type(metrics).__name__}")
    if not isinstance(history, Mapping):
        raise ValueError(f"history must be a dict of lists, got {type(history).__name__}")
    if not isinstance(turntable_frames, numbers.Integral) or turntable_frames < 0:
        raise ValueError(f"turntable_frames must be an integer >= 0, got {turntable_frames!r}")
    if not isinstance(max_size, numbers.Integral) or max_size < 16:
        raise ValueError(f"max_size must be an integer >= 16, got {max_size!r}")
    svg = _loss_svg(history)
    view_rows = metrics.get("views") or []
    if not isinstance(view_rows, Sequence) or not all(isinstance(r, Mapping) for r in view_rows):
        raise ValueError('metrics["views"] must be a list of dicts')
    by_stem = {str(r.get("view")): r for r in view_rows}

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".report-", dir=out))
    try:
        images = work / "report"
        images.mkdir()
        finite = np.isfinite(pts).all(axis=(1, 2))
        pts = pts[finite]
        map_pts = pts[_subsample(len(pts), REPORT_MAP_STRANDS, 1)]
        blocks = []
        for i, view in enumerate(views):
            cam = view.camera
            h, w = _report_size(cam.height, cam.width, max_size)
            small = cam if (h, w) == cam.size else cam.resized(h, w)
            photo = np.asarray(view.image, dtype=np.uint8)
            if (h, w) != cam.size:
                photo = cv2.resize(photo, (w, h), interpolation=cv2.INTER_AREA)
            mask = np.asarray(view.mask, dtype=np.uint8) * 255
            if (h, w) != cam.size:
                mask = cv2.resize(mask, (w, h), interpolation=cv2.INTER_AREA)
            mask = mask > 127
            theta_m, conf = (_numpy(a).astype(np.float32) for a in orientations[i])
            theta_m, conf = _nearest(theta_m, h, w), np.nan_to_num(_nearest(conf, h, w))
            proj = project_strands(map_pts, small, head_mesh)
            theta_s, coverage = strand_orientation_image(proj, h, w)
            cmp = _compare(theta_s, coverage, theta_m, conf, mask, CONFIDENT)
            drawn = draw_strands(photo, proj, max_strands=REPORT_OVERLAY_STRANDS, seed=i)
            overlay = cv2.addWeighted(drawn, 0.8, photo, 0.2, 0)
            name = f"{i:03d}_{_safe_name(view.stem)}"
            files = [
                (f"{name}_overlay.jpg", overlay, "photo with strands"),
                (f"{name}_orientation_error.jpg", _error_image(photo, mask, cmp["_error"]),
                 "orientation error"),
                (f"{name}_mask.jpg", _mask_image(photo, mask, cmp["_footprint"]),
                 "mask comparison"),
            ]  # fmt: skip
            tags = []
            for fname, rgb, alt in files:
                _write_jpeg(images / fname, rgb)
                tags.append(_img(f"report/{fname}", f"{view.stem}: {alt}", h, w))
            row = by_stem.get(view.stem)
            if row is not None:
                caption = (
                    f"orientation error {_fmt(row.get('orientation_error_deg'))}°, "
                    f"mask IoU {_fmt(row.get('mask_iou'))}"
                )
            else:
                caption = (
                    f"at report size: orientation error "
                    f"{_fmt(cmp['orientation_error_deg'])}°, mask IoU {_fmt(cmp['mask_iou'])}"
                )
            blocks.append(
                f'<div class="view"><div class="caption"><b>{html.escape(view.stem)}</b> '
                f"&mdash; {caption}</div>{''.join(tags)}</div>"
            )

        turntable = []
        if turntable_frames and len(pts):
            tt_pts = pts[_subsample(len(pts), REPORT_TURNTABLE_STRANDS, 2)]
            rng = np.random.default_rng(3)
            colours = _HAIR * rng.lognormal(0.0, 0.18, size=(len(tt_pts), 1))
            for cam in _turntable_cameras(tt_pts, views, int(turntable_frames), int(max_size)):
                _write_jpeg(images / cam.name, _turntable_frame(tt_pts, colours, cam, head_mesh))
                turntable.append(_img(f"report/{cam.name}", cam.name, cam.height, cam.width))

        summary = (
            f"{len(pts)} strands of {pts.shape[1]} points, {len(views)} views"
            + (", with the head mesh" if head_mesh is not None else "")
            + f"; maps from {len(map_pts)} strands at report size, "
            f"confidence &ge; {CONFIDENT:g}."
        )
        page = _html_page(
            title,
            summary,
            _metrics_html(metrics),
            _views_table(view_rows) if view_rows else "",
            svg,
            "\n".join(turntable),
            "\n".join(blocks),
        )
        (work / "report.html").write_text(page, encoding="utf-8")
        _replace_dir(images, out / "report", work / "old-report")
        os.replace(work / "report.html", out / "report.html")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out / "report.html"
