"""The benchmark's methods: each turns a capture folder into a groom.

A method is ``(capture_dir, work) -> Curves``: it reads the capture through
:func:`recon.capture.load_capture`, like a user's (none sees ``gt/``), may
write what it likes under ``work``, and returns the groom in the capture's
frame. :data:`METHODS` holds the baselines (``mean``, ``retrieval``), the
prior-free fit (``points``), the reconstruction's stages (``hairstyle``), the
full pipeline (``full``; ``full-no-dense`` without stage 5) and the multi-view line field alone
(``geometry``, a point set: :data:`POINT_SET_METHODS`, each oriented point
returned as a 1 mm segment along its tangent). Every other prior of
:mod:`prior.registry` is a method too, ``prior:NAME`` (the full pipeline with
that prior; :func:`prior_method` maps ``groomgen`` to ``full`` and ``none`` to
``points``, which are the same runs).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from prior import GroomfitError
from prior.strands import Curves

__all__ = [
    "METHODS",
    "DEFAULT_METHODS",
    "POINT_SET_METHODS",
    "SEGMENT_M",
    "as_segments",
    "segment_points",
    "capture_alignment",
    "place_in_capture",
    "method_mean",
    "method_retrieval",
    "method_points",
    "method_hairstyle",
    "method_full",
    "method_full_no_dense",
    "method_geometry",
    "prior_method",
    "method_names",
    "resolve_method",
]


def capture_alignment(capture_dir: Path):
    """The capture and its template -> capture :class:`recon.align.HeadAlignment`:
    the capture's ``head_transform.json`` (per-axis scale included) when it has
    one, else solved by :func:`recon.align.align_head` as the reconstruction does."""
    from recon.align import align_head
    from recon.capture import load_capture

    capture = load_capture(capture_dir)
    if capture.head_transform is not None:
        return capture, capture.head_transform
    alignment = align_head(
        points=capture.points,
        masks=[v.mask for v in capture.views] if capture.points is None else None,
        cameras=capture.cameras,
    )
    return capture, alignment


def place_in_capture(strands: np.ndarray, alignment) -> Curves:
    """Template-frame ``strands (N, L, 3)`` (m) moved into the capture frame by
    ``alignment`` (a :class:`recon.align.HeadAlignment`)."""
    n, length, _ = strands.shape
    pts = alignment.to_capture(strands.reshape(-1, 3))
    return Curves(pts, np.full(n, length))


def method_mean(capture_dir: Path, work: Path) -> Curves:
    """The prior's mean hairstyle (the mean code decoded to guides, bilinearly
    upsampled to the dense scalp map), placed by the head alignment. Needs no
    fitting; a floor every method must beat."""
    import torch

    from prior.densify import upsample
    from prior.model import GroomPrior

    _, alignment = capture_alignment(capture_dir)
    prior = GroomPrior.load()
    with torch.no_grad():
        guides = prior.decode(prior.hairstyle_vae.code_mean[None])
    dense = upsample(guides.strands[0], guides.present[0], method="bilinear")
    return place_in_capture(dense.points.numpy(), alignment)


def _silhouette_score(points: np.ndarray, views, radius_px: float = 4.0) -> float:
    """Mean over views of F1 between the hair mask and the strands' footprint
    (projected points dilated by ``radius_px``): how well a groom covers the
    hair and only the hair."""
    import cv2
    import torch

    from recon.distortion import project

    total = 0.0
    pts = torch.from_numpy(points.reshape(-1, 3))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(radius_px) + 1,) * 2)
    for view in views:
        h, w = view.mask.shape
        uv, z = project(pts, view.camera)
        uv = uv.round().long().numpy()
        ok = (z.numpy() > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        foot = np.zeros((h, w), np.uint8)
        foot[uv[ok, 1], uv[ok, 0]] = 1
        foot = cv2.dilate(foot, kernel).astype(bool)
        inter = (foot & view.mask).sum()
        precision = inter / max(foot.sum(), 1)
        recall = inter / max(view.mask.sum(), 1)
        total += 2 * precision * recall / max(precision + recall, 1e-12)
    return total / max(len(views), 1)


def method_retrieval(capture_dir: Path, work: Path, seeds_per_category: int = 2) -> Curves:
    """The best procedural groom from a bank of training-split grooms (every
    category, ``seeds_per_category`` seeds), chosen by silhouette agreement
    with the hair masks in every view, then regenerated at full density."""
    from prior.synth import RECIPES, generate

    capture, alignment = capture_alignment(capture_dir)
    views = capture.views
    best, best_score = None, -1.0
    for category in RECIPES:
        for seed in range(seeds_per_category):
            guides = generate(category, seed, roots="guide").strands.points.numpy()
            moved = place_in_capture(guides, alignment).points.reshape(guides.shape)
            score = _silhouette_score(moved[:, ::4], views)
            if score > best_score:
                best, best_score = (category, seed), score
    dense = generate(best[0], best[1], roots="dense").strands.points.numpy()
    (Path(work) / "retrieved.json").write_text(
        json.dumps({"category": best[0], "seed": best[1], "silhouette_f1": best_score}) + "\n"
    )
    return place_in_capture(dense, alignment)


def _method_fit(
    mode: str, capture_dir: Path, work: Path, prior: str = "groomgen", **overrides
) -> Curves:
    """:func:`recon.fit.reconstruct` with the default (``fast``) preset in ``mode``
    with ``prior`` (and ``overrides`` of the config); the groom comes back in the
    capture frame."""
    from prior.formats import read_curves
    from recon.config import preset_config
    from recon.fit import reconstruct

    cfg = preset_config("fast", mode=mode, prior=prior, report=mode == "full", **overrides)
    folder = Path(work) / (mode if prior == "groomgen" else f"{mode}-{prior}")
    result = reconstruct(capture_dir, folder, cfg, overwrite=True, progress=False)
    return read_curves(result.paths["groom_data"])


def method_points(capture_dir: Path, work: Path) -> Curves:
    """Prior-free (the prior ``none``): the guide points themselves optimised
    from straight strands with the reconstruction's image losses (plus
    bending/stretching regularisers), then densified like the full pipeline."""
    return _method_fit("full", capture_dir, work, prior="none")


def method_hairstyle(capture_dir: Path, work: Path) -> Curves:
    """The hairstyle code alone: stages 0-2 of the reconstruction, then densified."""
    return _method_fit("hairstyle", capture_dir, work)


def method_full(capture_dir: Path, work: Path) -> Curves:
    """The full reconstruction (``groomfit reconstruct``, fast preset, with its report)."""
    return _method_fit("full", capture_dir, work)


def method_full_no_dense(capture_dir: Path, work: Path) -> Curves:
    """The full reconstruction without stage 5, the dense fit
    (``groomfit reconstruct --dense-steps 0``; the fast preset before 2026-12-21)."""
    return _method_fit("full", capture_dir, work, dense_steps=0)


SEGMENT_M = 0.001
"""Length (metres) of the segment a point-set method returns per oriented point."""


def as_segments(points: np.ndarray, tangents: np.ndarray, length: float = SEGMENT_M) -> Curves:
    """Oriented points ``(N, 3)`` (m) with unit ``tangents (N, 3)`` as N two-point
    strands ``length`` long, centred on the points: how a point set travels
    through the bench's groom files (:func:`segment_points` undoes it)."""
    p = np.asarray(points, np.float64)
    t = np.asarray(tangents, np.float64) * (0.5 * length)
    return Curves(np.stack([p - t, p + t], 1).reshape(-1, 3), np.full(len(p), 2))


def segment_points(groom: Curves) -> tuple[np.ndarray, np.ndarray]:
    """``(points (N, 3), tangents (N, 3))`` of a groom of two-point strands (the
    inverse of :func:`as_segments`); anything else is a :class:`prior.GroomfitError`."""
    counts = np.asarray(groom.counts)
    if not (counts == 2).all():
        raise GroomfitError("a point-set method must return two-point strands")
    ends = np.asarray(groom.points, np.float64).reshape(-1, 2, 3)
    t = ends[:, 1] - ends[:, 0]
    return ends.mean(1), t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)


def method_geometry(capture_dir: Path, work: Path) -> Curves:
    """The line field alone: stage 1b of the reconstruction
    (:func:`recon.geometry.hair_geometry`, default settings, the fast preset's
    image size) in the capture frame, as :func:`as_segments`. What LPMVS-like
    multi-view stereo would output; scored as a point set (precision, and the
    covered fraction of the visible hair surface), not as strands."""
    from prior.head import template_head
    from recon.capture import load_capture
    from recon.config import preset_config
    from recon.geometry import hair_geometry
    from recon.geometry.files import export_matrix, to_frame
    from recon.stages import alignment, load_views, orientations

    cfg = preset_config("fast")
    capture = load_capture(capture_dir)
    views = load_views(capture, cfg.run.max_image_size)
    orients = orientations(views, Path(work) / "orient")
    align = alignment(capture, Path(work), cfg.run.seed)
    geo = hair_geometry(views, orients, align, template_head())
    return as_segments(*to_frame(geo.points, geo.tangents, export_matrix(align, "capture")))


METHODS: dict[str, Callable[[Path, Path], Curves]] = {
    "mean": method_mean,
    "retrieval": method_retrieval,
    "points": method_points,
    "hairstyle": method_hairstyle,
    "full": method_full,
    "full-no-dense": method_full_no_dense,
    "geometry": method_geometry,
}
POINT_SET_METHODS = ("geometry",)
"""Methods whose result is an oriented point set, not a groom: scored by
:func:`recon.bench.run.score_point_set`, tabled apart."""
# what a plain `groomfit bench` runs: the baselines and the default pipeline
# (full-no-dense, without stage 5, is about 45 s faster per scene)
DEFAULT_METHODS = ("mean", "retrieval", "points", "hairstyle", "full")


def prior_method(prior: str) -> str:
    """The benchmark method that runs the full pipeline with ``prior``."""
    return {"groomgen": "full", "none": "points"}.get(prior, f"prior:{prior}")


def method_names() -> list[str]:
    """Every runnable method: :data:`METHODS`, then ``prior:NAME`` for the other priors."""
    from prior.registry import prior_names

    return list(METHODS) + [
        prior_method(p) for p in prior_names() if prior_method(p) not in METHODS
    ]


def resolve_method(name: str) -> Callable[[Path, Path], Curves]:
    """The method called ``name`` (one of :func:`method_names`); an unknown
    name is a :class:`prior.GroomfitError` that lists the known ones."""
    if name in METHODS:
        return METHODS[name]
    if name.startswith("prior:") and name in method_names():
        prior = name.split(":", 1)[1]
        return lambda capture, work: _method_fit("full", capture, work, prior=prior)
    raise GroomfitError(f"unknown method {name!r}; known: {', '.join(method_names())}")
