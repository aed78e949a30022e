"""The stages of a reconstruction, each a function a script or a test can call.

:func:`recon.fit.reconstruct` runs them in order (SPEC §3.9); a script can run
any of them on its own, e.g. to score hairstyle candidates on a capture::

    capture = load_capture(folder)
    views = load_views(capture, cfg.run.max_image_size)
    orient = orientations(views, work / "orient")
    align = alignment(capture, work, cfg.run.seed)
    obj = objective(views, orient, align, prior.head, cfg)

The fit runs in the template head frame: the cameras are re-expressed there
(:meth:`recon.align.HeadAlignment.head_frame_cameras`), the prior decodes
there, and :func:`to_output` maps results back to the capture frame. The
stages that optimise take a :class:`recon.optimise.RunState` so that they
checkpoint and resume.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from prior import GroomfitError
from recon.config import DensifyConfig, FitConfig, ObjectiveConfig
from recon.objective import (
    Objective,
    candidate_score,
    drift,
    spread_views,
)
from recon.optimise import RunState, optimise
from recon.project import ViewMaps
from recon.silhouette import outside_fraction

__all__ = [
    "alignment",
    "choose_hairstyle",
    "curves",
    "densify",
    "export",
    "fit_hairstyle",
    "fit_strands",
    "geometry",
    "hairstyle_candidates",
    "load_views",
    "objective",
    "orientations",
    "prune_outside",
    "report",
    "to_output",
    "view_maps",
]


# ----------------------------------------------------------------------------- (0) load


def load_views(capture, max_size: int) -> list:
    """The capture's views (:class:`recon.capture.View`) downscaled so the long
    side fits ``max_size`` pixels (images INTER_AREA, masks nearest)."""
    import cv2

    from recon.capture import View

    views = []
    for v in capture.views:
        h, w = v.mask.shape
        f = min(1.0, max_size / max(h, w))
        if f < 1.0:
            nh, nw = max(1, round(h * f)), max(1, round(w * f))
            img = cv2.resize(v.image, (nw, nh), interpolation=cv2.INTER_AREA)
            mask = (
                cv2.resize(v.mask.astype(np.uint8), (nw, nh), interpolation=cv2.INTER_NEAREST) > 0
            )
            views.append(View(v.camera.resized(nh, nw), img, mask, v.stem))
        else:
            views.append(v)
    return views


def orientations(
    views, folder: Path, *, progress: bool = False, reuse: bool = False
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(theta (H, W), confidence (H, W))]`` of every view, saved in ``folder``
    (:func:`recon.orientation.save_orientation`); with ``reuse``, maps already
    there with the view's size are read instead of computed."""
    from tqdm import tqdm

    from recon.orientation import load_orientation, orientation_maps, save_orientation

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    result = []
    for v in tqdm(views, desc="orientation", unit="view", disable=not progress):
        if reuse:
            try:
                theta, conf = load_orientation(folder, v.stem)
                if theta.shape == v.mask.shape:
                    result.append((theta, conf))
                    continue
            except (GroomfitError, OSError, ValueError):
                pass
        theta, conf = orientation_maps(v.image[None], v.mask[None])
        theta, conf = np.asarray(theta[0]), np.asarray(conf[0])
        save_orientation(folder, v.stem, theta, conf)
        result.append((theta, conf))
    return result


# ----------------------------------------------------------------------------- (1) align


def alignment(capture, out: Path, seed: int, *, reuse: bool = False):
    """The template head placed in the capture (:class:`recon.align.HeadAlignment`),
    written to ``out/head_transform.json``. A ``head_transform.json`` in the
    capture overrides the solver; with ``reuse`` the one in ``out`` is read."""
    from recon.align import align_head, load_head_alignment, save_head_transform

    saved = Path(out) / "head_transform.json"
    if reuse and saved.is_file():
        return load_head_alignment(saved)
    if capture.head_transform is not None:  # the capture's override, read by load_capture
        result = capture.head_transform
    else:
        result = align_head(
            points=capture.points,
            masks=[v.mask for v in capture.views] if capture.points is None else None,
            cameras=capture.cameras,
            seed=seed,
        )
    save_head_transform(saved, result)
    return result


def geometry(views, orients, align, head, out: Path, run: RunState, frame: str):
    """Stage 1b: the capture's hair volume and 3D line field
    (:func:`recon.geometry.hair_geometry`, fit frame), written to
    ``out/geometry/`` (``lines.ply`` and ``volume.npz`` in the export
    ``frame``) and checkpointed; a finished stage is read back."""
    from recon.geometry import HairGeometry, hair_geometry, view_agreement
    from recon.geometry.files import export_matrix, save_volume, to_frame, write_lines
    from recon.geometry.volume import Volume

    # not "photo": NaN (not checked finite) where the orientation cue picked the depth
    shapes = {"points": (-1, 3), "tangents": (-1, 3), "confidence": (-1,), "inliers": (-1,),
              "occupied": (-1, -1, -1), "origin": (3,), "voxel": (1,)}  # fmt: skip
    saved = run.ckpt.load_tensors("geometry", shapes) if run.done("geometry") else None
    if saved is not None:
        volume = Volume(saved["occupied"].bool().numpy(), saved["origin"].double().numpy(),
                        float(saved["voxel"][0]))  # fmt: skip
        photo = saved.get("photo", torch.full((len(saved["points"]),), float("nan")))
        agreement = saved.get("view_agreement")  # absent from a checkpoint made before it
        if agreement is None or agreement.shape != (len(views),) or not agreement.isfinite().all():
            agreement = torch.from_numpy(view_agreement(views, align, head, volume))
        return HairGeometry(saved["points"].numpy(), saved["tangents"].numpy(),
                            saved["confidence"].numpy(), saved["inliers"].numpy(),
                            photo.numpy(), volume, agreement.double().numpy())  # fmt: skip
    geo = hair_geometry(views, orients, align, head, progress=lambda m: run.log(f"[geometry] {m}"))
    folder = Path(out) / "geometry"
    folder.mkdir(parents=True, exist_ok=True)
    matrix = export_matrix(align, frame)
    write_lines(folder / "lines.ply", *to_frame(geo.points, geo.tangents, matrix))
    save_volume(folder / "volume.npz", geo.volume, matrix)
    run.ckpt.save_tensors("geometry", {
        "points": torch.from_numpy(geo.points), "tangents": torch.from_numpy(geo.tangents),
        "confidence": torch.from_numpy(geo.confidence), "photo": torch.from_numpy(geo.photo),
        "inliers": torch.from_numpy(np.asarray(geo.inliers, np.int64)),
        "occupied": torch.from_numpy(geo.volume.occupied.astype(np.uint8)),
        "origin": torch.from_numpy(np.asarray(geo.volume.origin, np.float64)),
        "voxel": torch.tensor([geo.volume.voxel], dtype=torch.float64),
        "view_agreement": torch.from_numpy(np.asarray(geo.view_agreement, np.float64)),
    })  # fmt: skip
    return geo


def view_maps(
    views, orients, align, head, cfg: ObjectiveConfig, seed: int, device
) -> list[ViewMaps]:
    """The per-view targets of the objective in the template head frame: the
    orientation field, the outside-distance map, ``cfg.coverage_pixels`` mask
    pixels (seeded) and the head's depth map."""
    import cv2

    from recon.project import head_depth, orientation_field

    cams = align.head_frame_cameras([v.camera for v in views])
    scale = torch.as_tensor(align.per_axis_scale, dtype=torch.float64)
    verts = torch.from_numpy(np.asarray(head.mesh.vertices)) * scale
    faces = torch.from_numpy(np.asarray(head.mesh.faces))
    rng = np.random.default_rng([seed, 11])
    maps = []
    for v, cam, (theta, conf) in zip(views, cams, orients, strict=True):
        mask = v.mask.astype(bool)
        if not mask.any():
            raise GroomfitError(f"view {v.stem}: the hair mask is empty")
        outside = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
        rows, cols = np.nonzero(mask)
        pick = rng.choice(len(rows), size=min(cfg.coverage_pixels, len(rows)), replace=False)
        pick.sort()
        maps.append(
            ViewMaps(
                camera=cam,
                field=orientation_field(theta, conf, mask).to(device),
                outside=torch.from_numpy(outside).to(device),
                mask_pixels=torch.from_numpy(
                    np.stack([cols[pick], rows[pick]], 1).astype(np.float32)
                ).to(device),
                head_depth=head_depth(cam, verts, faces).to(device),
            )
        )
    return maps


def objective(views, orients, align, head, cfg: FitConfig, device="cpu",
              geometry=None, agreement=None) -> Objective:  # fmt: skip
    """The fit's :class:`recon.objective.Objective` over ``views``, with the 3D
    terms of ``geometry`` (a :class:`recon.geometry.HairGeometry`) when given.

    With ``agreement (V,)`` (:attr:`recon.geometry.HairGeometry.view_agreement`)
    and ``--view-weights agreement`` (the default) a view's loss may discount
    it only as far as its mask disagrees with the others (trust: robust
    weights of ``1 - agreement``, :func:`recon.losses.robust_view_mean`): a
    view where the groom is still wrong keeps its pull. Without it, the
    losses alone weight the views."""
    from recon.geometry.field import GeometryTerms
    from recon.losses import robust_weights

    maps = view_maps(views, orients, align, head, cfg.objective, cfg.run.seed, device)
    scale = torch.as_tensor(align.per_axis_scale, dtype=torch.float32, device=device)
    weights = cfg.objective.line_weight, cfg.objective.volume_weight
    # without weight the terms would only cost time (the geometry may still serve --grow)
    terms = None if geometry is None or not any(weights) else GeometryTerms(geometry, device=device)
    trust = None
    if agreement is not None and cfg.objective.view_weights == "agreement":
        disagreement = 1.0 - torch.as_tensor(np.asarray(agreement, np.float64)).clamp(0.0, 1.0)
        trust = robust_weights(disagreement).float().to(device)
    return Objective(maps, scale, head.sdf.to(device), cfg.objective, terms, trust)


# ----------------------------------------------------------------------------- (2) hairstyle


GROWN_REFINE = 200
"""Steps that move the grown guides' encoded code towards them (:meth:`prior.model.GroomPrior.refine_code`)."""


def hairstyle_candidates(prior, cfg: FitConfig, progress: bool = False,
                         geometry=None) -> torch.Tensor:  # fmt: skip
    """``(K, H)`` starting hairstyle codes: ``cfg.steps.candidates`` prior samples,
    the mean, (``cfg.steps.bank``) the encoded procedural bank and
    (``cfg.steps.grown``, with the capture's ``geometry``) the code of guides
    grown through its line field (:func:`grown_hairstyle`)."""
    from recon.hairstyle_bank import hairstyle_bank

    device = prior.roots.device
    s = cfg.steps
    cands = [prior.hairstyle_candidates(cfg.run.seed, s.candidates)] if s.candidates else []
    cands.append(torch.zeros(1, prior.hairstyle_size, device=device))  # the mean
    if s.bank:
        cands.append(hairstyle_bank(prior, progress=progress).to(device))
    if s.grown and geometry is not None and len(geometry.points):
        code = grown_hairstyle(prior, geometry)
        if code is not None:
            cands.append(code.to(device))
    return torch.cat(cands)


@torch.no_grad()
def grown_hairstyle(prior, geometry) -> torch.Tensor | None:
    """``(1, H)`` the code of guides grown from the prior's guide roots through
    the line field of ``geometry`` (:func:`recon.geometry.growth.grow_guides`),
    encoded and, where the prior can, refined towards them (``GROWN_REFINE``
    steps): a start that comes from the capture, not from a recipe; None when
    no guide grows. The recipes' candidates miss hair that none of them
    resembles: on harolongo on its own head this start scores 3.5 where the
    best of the 121 others scores 6.1, and F1 rises by 0.04-0.06; on bob it also
    wins and F1 falls by 0.18, so it is off by default
    (``benchmarks/RESULTS.md``, first section)."""
    from prior.head import GUIDE_RES
    from recon.geometry.growth import grow_guides

    normals = torch.as_tensor(prior.head.scalp(GUIDE_RES).roots()[1], dtype=torch.float32)
    strands, present = grow_guides(geometry, prior.roots.cpu().float(), normals)
    if not bool(present.any()):
        return None
    device = prior.roots.device
    return prior.encode_guides(strands[None].to(device), present[None].to(device),
                               refine=GROWN_REFINE)  # fmt: skip


@torch.no_grad()
def _scores(prior, obj: Objective, codes: torch.Tensor) -> list[float]:
    """:func:`recon.objective.candidate_score` of each of ``codes (K, H)``,
    decoded 16 at a time."""
    scores = []
    for i in range(0, len(codes), 16):
        g = prior.decode_hairstyle(codes[i : i + 16])
        for s, p in zip(g.strands, g.present, strict=True):
            scores.append(candidate_score(obj, s, p))
    return scores


@torch.no_grad()
def choose_hairstyle(prior, obj: Objective, codes: torch.Tensor, screen_views: int = 0,
                     screen_keep: int = 16) -> tuple[int, list[float]]:  # fmt: skip
    """The index of the best of ``codes (K, H)`` by :func:`recon.objective.candidate_score`
    and the score of each on every view.

    Coarse to fine with ``screen_views``: every candidate is scored on that
    many views spread over the capture (:func:`recon.objective.spread_views`)
    and only the best ``screen_keep`` on every view; the others' scores are
    ``inf``. 0 scores every candidate on every view.
    """
    rows = list(range(len(codes)))
    if 0 < screen_views < len(obj.views) and screen_keep < len(codes):
        few = obj.with_views(spread_views([v.camera for v in obj.views], screen_views))
        rough = _scores(prior, few, codes)
        rows = sorted(np.argsort(rough, kind="stable")[:screen_keep].tolist())
    full = _scores(prior, obj, codes[rows])
    scores = [float("inf")] * len(codes)
    for r, s in zip(rows, full, strict=True):
        scores[r] = s
    return int(np.argmin(scores)), scores


def _hairstyle_start(prior, obj: Objective, cfg: FitConfig, run: RunState,
                     geometry=None) -> torch.Tensor:  # fmt: skip
    """``(1, H)``: the best candidate, chosen once and checkpointed."""
    init = run.ckpt.load_tensors("hairstyle_init", {"u": (1, prior.hairstyle_size)})
    if init is not None:
        return init["u"].to(prior.roots.device)
    codes = hairstyle_candidates(prior, cfg, progress=run.progress, geometry=geometry)
    best, scores = choose_hairstyle(
        prior, obj, codes, cfg.steps.screen_views, cfg.steps.screen_keep
    )
    u0 = codes[best][None]
    run.ckpt.save_tensors("hairstyle_init", {"u": u0})
    run.state["hairstyle_candidates"] = {
        "tried": len(scores),
        "scored_on_every_view": int(np.isfinite(scores).sum()),
        "best": best,
        "best_score": round(scores[best], 5),
    }
    run.save()
    run.log(f"[hairstyle] best of {len(scores)} candidates: #{best}, score {scores[best]:.4f}")
    return u0


def fit_hairstyle(prior, obj: Objective, cfg: FitConfig, run: RunState,
                  geometry=None) -> torch.Tensor:  # fmt: skip
    """Stage 2: the hairstyle code ``(1, H)``, gradient descent from the best
    candidate (:func:`hairstyle_candidates`, with the capture's ``geometry``)
    in a trust region around its decoding."""
    u0 = _hairstyle_start(prior, obj, cfg, run, geometry)
    with torch.no_grad():
        anchor = prior.decode_hairstyle(u0).strands[0]
    weight = cfg.objective.anchor_weight

    def loss(u, step):
        g = prior.decode_hairstyle(u)
        total, terms = obj(g.strands[0], g.present[0])
        reg = prior.hairstyle_regulariser(u) + weight * drift(g.strands[0], anchor)
        return total + reg, terms

    return optimise("hairstyle", u0, loss, cfg.steps.hairstyle_steps, cfg.steps.lr_hairstyle, run)


# ----------------------------------------------------------------------------- (3) strands


def fit_strands(
    prior, obj: Objective, u: torch.Tensor | None, cfg: FitConfig, run: RunState
) -> tuple[torch.Tensor, torch.Tensor]:
    """Stage 3: the per-guide codes ``(T, D)`` and which guides have hair ``(T,)``.

    Starts from ``u``'s decoding, in its trust region, or (``u`` None: a prior
    without a hairstyle code) from the prior's own start without one. In
    ``hairstyle`` mode the start is returned unfitted.
    """
    device = prior.roots.device
    if u is not None:
        with torch.no_grad():
            g = prior.decode_hairstyle(u)
        present, latents, anchor = g.present[0].clone(), g.latents[0], g.strands[0]
    else:
        present = torch.ones(len(prior.texels), dtype=torch.bool, device=device)
        latents, anchor = prior.initial_strands().to(device), None
    if cfg.run.mode != "full":
        return latents, present
    weight = cfg.objective.anchor_weight

    def loss(z, step):
        strands = prior.decode_strands(z[None])[0]
        total, terms = obj(strands, present)
        if anchor is not None:
            total = total + weight * drift(strands[present], anchor[present])
        return total + prior.strand_regulariser(z, present), terms

    steps = round(cfg.steps.strand_steps * prior.strand_steps_scale)
    lr = cfg.steps.lr_strands if cfg.steps.lr_strands is not None else prior.strand_lr
    return optimise("strands", latents, loss, steps, lr, run), present


@torch.no_grad()
def prune_outside(
    guides: torch.Tensor, present: torch.Tensor, obj: Objective, threshold: float
) -> tuple[torch.Tensor, int]:
    """``present`` without the guides of which more than ``threshold`` of the
    seen points lie outside the masks (never all of them), and how many went."""
    if threshold >= 1.0:
        return present, 0
    drop = present & (outside_fraction(guides, obj) > threshold)
    if int(drop.sum()) < int(present.sum()):
        return present & ~drop, int(drop.sum())
    return present, 0


# ----------------------------------------------------------------------------- (4) densify


def densify(prior, guides: torch.Tensor, present: torch.Tensor, cfg: DensifyConfig,
            run: RunState):  # fmt: skip
    """Stage 4: guides ``(T, 100, 3)`` -> the dense groom (:class:`prior.strands.Strands`,
    template frame) and the densification report."""
    run.log(f"[densify] {int(present.sum())} guides ({cfg.upsample})")
    return prior.densify(
        guides.cpu(), present.cpu(), method=cfg.upsample, frame=cfg.upsample_frame,
        detail_sigma=cfg.detail_sigma, refine=cfg.refine,
        progress=lambda s, sec, n: run.log(f"[densify] {s}: {n} strands, {sec:.1f} s"),
    )  # fmt: skip


# ----------------------------------------------------------------------------- (6) export


def to_output(points: np.ndarray, align, frame: str) -> np.ndarray:
    """Template-frame points ``(..., 3)`` in the export ``frame`` (``capture`` or ``head``)."""
    if frame == "head":
        return np.asarray(points, dtype=np.float64)
    return align.to_capture(points)


def curves(points: np.ndarray):
    """``(N, L, 3)`` -> :class:`prior.strands.Curves` of N strands of L points."""
    from prior.strands import Curves

    n, length, _ = points.shape
    return Curves(points.reshape(-1, 3), np.full(n, length))


def export(out: Path, dense: np.ndarray, guides: np.ndarray, codes: dict, cfg: FitConfig,
           align) -> dict[str, Path]:  # fmt: skip
    """Stage 6's files: ``groom.usd`` (+ ``groom.abc`` with the Alembic extra) of
    ``dense (N, 100, 3)`` and ``guides.usd`` of ``guides (T, 100, 3)``, both
    already in the export frame, and ``codes.safetensors`` (template frame).
    Returns name -> path."""
    from prior.formats import alembic, write_curves
    from prior.model import save_codes

    out = Path(out)
    paths = {"groom_usd": out / "groom.usd"}
    groom = curves(dense.astype(np.float32))
    write_curves(paths["groom_usd"], groom)
    if alembic.available():
        paths["groom_abc"] = out / "groom.abc"
        write_curves(paths["groom_abc"], groom)
    paths["guides_usd"] = out / "guides.usd"
    write_curves(paths["guides_usd"], curves(guides.astype(np.float32)))
    paths["codes"] = out / "codes.safetensors"
    save_codes(paths["codes"], codes, prior=cfg.run.prior, mode=cfg.run.mode, frame="template")
    return paths


def report(out: Path, views, orients, dense: np.ndarray, align, head, cfg: FitConfig,
           metrics: dict, history: dict, geo=None) -> list[dict]:  # fmt: skip
    """Per-view metrics and ``report.html`` of ``dense (N, 100, 3)`` (export
    frame), drawn on at most 20K strands (seeded); with the geometry stage's
    ``geo`` (fit frame), its volume and line field in every view."""
    import trimesh

    from recon.geometry import GeometryConfig
    from recon.geometry.files import export_matrix
    from recon.metrics import view_metrics
    from recon.report import LineField, write_report

    rng = np.random.default_rng(cfg.run.seed)
    sub = (
        dense
        if len(dense) <= 20000
        else dense[np.sort(rng.choice(len(dense), 20000, replace=False))]
    )
    sub_capture = align.to_capture(sub) if cfg.run.export_frame == "head" else sub
    mesh = trimesh.Trimesh(
        align.to_capture(np.asarray(head.mesh.vertices)), head.mesh.faces, process=False
    )
    rows = view_metrics(sub_capture, views, orients, head_mesh=mesh)
    lines = None
    if geo is not None:  # stage 1b ran with the default settings
        lines = LineField.from_geometry(geo, export_matrix(align, "capture"),
                                        GeometryConfig().depth_range_mm)  # fmt: skip
    write_report(
        out, views=views, strands=sub_capture, orientations=orients,
        metrics=dict(metrics, views=rows), history=history, head_mesh=mesh, line_field=lines,
        scene=_scene_page(sub_capture, views, align, geo),
    )  # fmt: skip
    return rows


def _scene_page(strands: np.ndarray, views, align, geo) -> str:
    """The report's 3D view (:func:`recon.viewer.scene_html`) of ``strands
    (N, L, 3)`` (capture frame) with the head, the cameras and, after stage 1b,
    the line field and the hair volume's surface (toggled off)."""
    from recon.geometry.files import export_matrix, to_frame
    from recon.viewer import CameraView, ViewScene, scene_html
    from recon.viewer.scene import placed_head, volume_surface

    head, up = placed_head(align)
    scene = ViewScene("run", "reconstruction", groom=np.asarray(strands, np.float32), head=head,
                      up=up, alignment=align,
                      views=[CameraView(v.camera, v.image, v.mask) for v in views])  # fmt: skip
    if geo is not None:
        to_capture = export_matrix(align, "capture")
        pts, tan = to_frame(geo.points, geo.tangents, to_capture)
        scene.lines = (np.asarray(pts, np.float32), np.asarray(tan, np.float32))
        scene.volume, scene.voxel = volume_surface(geo.volume, to_capture)
    return scene_html(scene)
