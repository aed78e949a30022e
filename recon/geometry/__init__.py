"""Multi-view hair geometry: the hair volume and a 3D line field, before any strand.

:func:`hair_geometry` runs after the head alignment (:mod:`recon.stages`): it
carves the hair volume from the masks (:mod:`recon.geometry.volume`), then
finds oriented points on its outer surface whose 2D orientations agree across
the views (:mod:`recon.geometry.lines`). :mod:`recon.geometry.files` writes
them (``lines.ply``, ``volume.npz``); :mod:`recon.geometry.score` compares them
with a ground-truth groom.

Frame: the fit's -- the template head frame in metres, the head scaled by the
alignment's per-axis scale; :func:`recon.geometry.files.to_frame` maps results
to the export frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import torch

from prior import GroomfitError
from recon.geometry.fusion import consistent, depth_map
from recon.geometry.lines import LineViews, RaySearch, fuse, line_points
from recon.geometry.photo import PhotoView, neighbours
from recon.geometry.volume import (
    ViewData,
    Volume,
    hair_volume,
    mask_agreement,
    surface_depth,
    surface_voxels,
)

__all__ = ["DEPTH_CUES", "GeometryConfig", "HairGeometry", "hair_geometry", "view_agreement"]

DEPTH_CUES = ("photo", "orientation")


@dataclass(frozen=True)
class GeometryConfig:
    """Settings of :func:`hair_geometry`.

    Attributes:
        voxel_mm: edge of the hair volume's voxels (mm).
        k: views that may put a hair voxel outside their mask (wrong masks,
            bumped cameras) before it is carved.
        min_views: views that must see a voxel inside their mask.
        stride: every ``stride``-th mask pixel per axis starts a ray.
        depth_range_mm: how far behind the hull's surface a ray is searched (mm).
        depth_step_mm: the search step along the ray (mm).
        max_angle_deg: largest angle between a tangent and an agreeing view's plane.
        min_inliers: views (the starting one included) that must agree on a point.
        min_orient_conf: orientation confidence a starting pixel needs.
        min_confidence: confidence in [0, 1] a point needs to be kept.
        fuse_mm: one point per cell of this size (mm) survives.
        depth_cue: what picks a ray's depth: ``"photo"`` (image patches agree
            with the neighbouring views) or ``"orientation"`` (2D orientations
            agree across the views); see :mod:`recon.geometry.lines`.
        patch_radius: radius (px) of the photo cue's square patches.
        photo_views: neighbouring views (closest optical axes, within 80°)
            each view's patches are compared with.
        min_photo: the mean normalised cross-correlation in [-1, 1] a point's
            patches need (photo cue).
        confirm_views: neighbouring views (of the ``photo_views``) that must
            have found a point at the same depth (0: no check);
            :mod:`recon.geometry.fusion`.
        confirm_mm: how close (mm, along the neighbour's ray) that point must be.
    """

    voxel_mm: float = 2.0
    k: int = 1
    min_views: int = 2
    stride: int = 2
    depth_range_mm: float = 25.0
    depth_step_mm: float = 1.0
    max_angle_deg: float = 10.0
    min_inliers: int = 3
    min_orient_conf: float = 0.3
    min_confidence: float = 0.5
    fuse_mm: float = 1.0
    depth_cue: str = "photo"
    patch_radius: int = 3
    photo_views: int = 4
    min_photo: float = 0.2
    confirm_views: int = 1
    confirm_mm: float = 2.0

    def __post_init__(self) -> None:
        positive = ("voxel_mm", "depth_range_mm", "depth_step_mm", "max_angle_deg", "fuse_mm",
                    "confirm_mm")  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise GroomfitError(f"geometry: {name} must be a positive number, not {value!r}")
        integers = (("k", 0), ("min_views", 1), ("stride", 1), ("min_inliers", 2), ("patch_radius", 1),
                    ("photo_views", 1), ("confirm_views", 0))  # fmt: skip
        for name, least in integers:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < least:
                raise GroomfitError(
                    f"geometry: {name} must be an integer >= {least}, not {value!r}"
                )
        for name in ("min_orient_conf", "min_confidence"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value <= 1):
                raise GroomfitError(f"geometry: {name} must be in [0, 1], not {value!r}")
        if not (isinstance(self.min_photo, (int, float)) and -1 <= self.min_photo <= 1):
            raise GroomfitError(f"geometry: min_photo must be in [-1, 1], not {self.min_photo!r}")
        if self.depth_cue not in DEPTH_CUES:
            raise GroomfitError(
                f"geometry: depth_cue must be one of {', '.join(DEPTH_CUES)}, not {self.depth_cue!r}"
            )
        if self.confirm_views > self.photo_views:
            raise GroomfitError(
                f"geometry: confirm_views ({self.confirm_views}) cannot exceed photo_views "
                f"({self.photo_views})"
            )
        if self.max_angle_deg >= 90:
            raise GroomfitError("geometry: max_angle_deg must be below 90")
        if not 0.5 <= self.voxel_mm <= 50:
            raise GroomfitError(f"geometry: voxel_mm must be in [0.5, 50], not {self.voxel_mm}")

    def offsets(self) -> np.ndarray:
        """``(K,)`` depths (metres) searched along a ray, relative to the hull's surface."""
        step = self.depth_step_mm / 1000
        return np.arange(-self.voxel_mm / 1000, self.depth_range_mm / 1000 + 0.5 * step, step)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


@dataclass
class HairGeometry:
    """The result of :func:`hair_geometry` (fit frame, metres).

    Attributes:
        points: ``(N, 3)`` float32 points on the outer hair surface.
        tangents: ``(N, 3)`` float32 unit undirected strand tangents.
        confidence: ``(N,)`` float32 in [0, 1].
        inliers: ``(N,)`` int views that agree on each point.
        photo: ``(N,)`` float32 photo score (mean NCC; NaN for the orientation cue).
        volume: the hair :class:`recon.geometry.volume.Volume`.
        view_agreement: ``(V,)`` float64 in [0, 1], how well each view's mask
            agrees with the other views
            (:func:`recon.geometry.volume.mask_agreement`); None when unknown.
    """

    points: np.ndarray
    tangents: np.ndarray
    confidence: np.ndarray
    inliers: np.ndarray
    photo: np.ndarray
    volume: Volume
    view_agreement: np.ndarray | None = None
    _field: object = field(default=None, init=False, repr=False, compare=False)

    def orientation_field(self):
        """The :class:`recon.geometry.growth.OrientationField` of these line
        points on this volume, built on first use and kept (stage 2's grown
        guides and stage 5b share it)."""
        if self._field is None:
            from recon.geometry.growth import OrientationField

            self._field = OrientationField(self.volume, self.points, self.tangents)
        return self._field


def _box(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where hair can be: the head's bounds grown by 20 cm, 60 cm downwards."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    return lo - np.array([0.2, 0.6, 0.2]), hi + np.array([0.2, 0.2, 0.2])


def _confirmed(found: list[tuple], cams, cfg: GeometryConfig) -> list[tuple]:
    """Each view's points that ``cfg.confirm_views`` of its neighbours confirm
    (:func:`recon.geometry.fusion.consistent`)."""
    maps = [depth_map(c, f[0], cfg.stride) for c, f in zip(cams, found, strict=True)]
    out = []
    for i, f in enumerate(found):
        near = neighbours(cams, i, cfg.photo_views, 80.0)
        keep = consistent(f[0], [(cams[j], maps[j]) for j in near], cfg.confirm_mm / 1000,
                          cfg.confirm_views)  # fmt: skip
        out.append(tuple(x[keep] for x in f))
    return out


def _view_data(views, alignment, head) -> tuple[list, list[ViewData], np.ndarray]:
    """The views' cameras and :class:`ViewData` in the fit frame, and the
    scaled head's ``(N, 3)`` vertices."""
    from recon.project import head_depth

    cams = alignment.head_frame_cameras([v.camera for v in views])
    verts = np.asarray(head.mesh.vertices) * np.asarray(alignment.per_axis_scale, np.float64)
    faces = torch.from_numpy(np.asarray(head.mesh.faces))
    data = [
        ViewData.build(c, v.mask, head_depth(c, torch.from_numpy(verts), faces).numpy())
        for c, v in zip(cams, views, strict=True)
    ]
    return cams, data, verts


def view_agreement(views, alignment, head, volume: Volume) -> np.ndarray:
    """``(V,)`` :func:`recon.geometry.volume.mask_agreement` of ``views`` (as
    for :func:`hair_geometry`) with the hair ``volume`` carved from them."""
    _, data, _ = _view_data(views, alignment, head)
    surface = surface_voxels(volume)
    hull = [surface_depth(volume, d.camera, surface) for d in data]
    return mask_agreement(data, hull, volume.voxel)


def hair_geometry(views, orients, alignment, head, config: GeometryConfig | None = None,
                  progress=None) -> HairGeometry:  # fmt: skip
    """The hair volume and the line field of a capture.

    Args:
        views: the capture's views (:class:`recon.capture.View`, capture frame,
            pinhole cameras), e.g. from :func:`recon.stages.load_views`.
        orients: ``[(theta (H, W), conf (H, W))]`` per view
            (:func:`recon.stages.orientations`).
        alignment: the :class:`recon.align.HeadAlignment` of the capture.
        head: the template head (:class:`prior.head.TemplateHead`).
        config: the settings.
        progress: optional ``callable(str)`` for one-line progress messages.

    Returns:
        the :class:`HairGeometry` in the fit frame.
    """
    cfg = config or GeometryConfig()
    say = progress or (lambda message: None)
    if len(views) != len(orients):
        raise GroomfitError(f"geometry: {len(views)} views but {len(orients)} orientation maps")
    if len(views) < cfg.min_inliers:
        raise GroomfitError(f"geometry: {len(views)} views; at least {cfg.min_inliers} needed")
    cams, data, verts = _view_data(views, alignment, head)
    scale_t = torch.as_tensor(alignment.per_axis_scale, dtype=torch.float32)

    def inside_head(points: torch.Tensor) -> torch.Tensor:
        return head.sdf(points / scale_t) < 0

    voxel = cfg.voxel_mm / 1000
    volume = hair_volume(data, _box(verts), voxel, cfg.k, cfg.min_views, inside_head)
    say(f"volume: {int(volume.occupied.sum())} voxels of {cfg.voxel_mm:g} mm")
    surface = surface_voxels(volume)
    hull = [surface_depth(volume, d.camera, surface) for d in data]
    agreement = mask_agreement(data, hull, voxel)
    say("masks against the hull (IoU): " + " ".join(f"{a:.2f}" for a in agreement))
    lviews = [
        LineViews.build(d, theta, conf, depth)
        for d, (theta, conf), depth in zip(data, orients, hull, strict=True)
    ]
    photos = None
    if cfg.depth_cue == "photo":
        photos = [PhotoView.build(d.camera, v.image) for d, v in zip(data, views, strict=True)]
    found = []
    for i in range(len(lviews)):
        search = RaySearch(
            stride=cfg.stride,
            offsets=cfg.offsets(),
            max_angle_deg=cfg.max_angle_deg,
            min_views=cfg.min_inliers,
            min_conf=cfg.min_orient_conf,
            cue=cfg.depth_cue,
            patch_radius=cfg.patch_radius,
            neighbours=tuple(neighbours(cams, i, cfg.photo_views, 80.0)),
            min_photo=cfg.min_photo,
        )
        found.append(line_points(i, lviews, search, photos))
        say(f"lines: view {i + 1}/{len(lviews)}, {len(found[-1][0])} points")
    if cfg.confirm_views > 0:
        found = _confirmed(found, cams, cfg)
        say(f"lines: {sum(len(f[0]) for f in found)} points confirmed by other views")
    pts, tan, conf, inl, photo = (torch.cat([f[j] for f in found]) for j in range(5))
    good = conf >= cfg.min_confidence
    pts, tan, conf, inl, photo = pts[good], tan[good], conf[good], inl[good], photo[good]
    rank = conf * photo.nan_to_num(1.0).clamp(min=0)  # the orientation cue: confidence alone
    keep = fuse(pts, rank, cfg.fuse_mm / 1000)
    say(f"lines: {len(keep)} points")
    return HairGeometry(
        pts[keep].numpy().astype(np.float32),
        tan[keep].numpy().astype(np.float32),
        conf[keep].numpy().astype(np.float32),
        inl[keep].numpy(),
        photo[keep].numpy().astype(np.float32),
        volume,
        agreement,
    )
