"""The reconstruction: a capture folder in, a dense groom and its report out.

Stages (SPEC §3.9), each checkpointed in ``OUT/checkpoints/`` so that
:func:`reconstruct` with ``resume=True`` continues after a crash or a kill
(``OUT`` lists what the run wrote, and a fresh start removes only that:
:mod:`recon.run_folder`):

0. ``load``      -- read the capture, resize to ``run.max_image_size``, compute
   orientation maps (saved in ``OUT/orient/``).
1. ``align``     -- place the template head in the capture (``OUT/head_transform.json``;
   a ``head_transform.json`` in the capture overrides the solver).
2. ``hairstyle`` -- the hairstyle code h: the best of ``steps.candidates`` prior
   samples and the encoded grooms of the procedural bank (every recipe of
   the prior's training data, see :func:`recon.hairstyle_bank.hairstyle_bank`) under the image
   loss with coverage weighted as much as spilling outside the masks
   (``objective.candidate_coverage_weight``), then gradient descent on h.
3. ``strands``   -- the per-guide strand codes (the latent-map at the scalp
   texels), initialised from h's decoding; then guides whose strands fall
   mostly outside the hair masks are marked bald.
4. ``densify``   -- guides -> ~150K strands (:mod:`prior.densify` upsampling +
   :mod:`prior.refine`); the dense groom is written as ``groom.data`` (with
   the dense fit on: kept in ``checkpoints/densified.safetensors`` for stage 5).
5. ``dense_fit`` -- optional (``dense.dense_steps > 0``, full mode): a smooth
   displacement field over the scalp and along the strands
   (:mod:`recon.dense_fit`) fitted to the images on sampled dense strands,
   applied to all of them; ``groom.data`` is then the moved groom. Before it
   is written, stage 5b (``dense.grow``) regrows strands the 3D line field
   contradicts and stage 5c (:mod:`recon.silhouette`) fits each strand the
   hair masks carve into them on its own (``dense.snap_steps``) and drops
   those still outside (``dense.carve``), in every mode.
6. ``export``    -- ``groom.usd`` (+ ``groom.abc`` with the Alembic extra),
   ``guides.usd``, ``codes.safetensors``, ``metrics.json``, ``report.html``.

Each stage is a function of :mod:`recon.stages` (settings: :mod:`recon.config`,
the loss: :mod:`recon.objective`, checkpoints: :mod:`recon.optimise`); this
module runs them in order and owns the run folder.

The prior is any :class:`prior.protocol.Prior` (``FitConfig.run.prior``, a
:mod:`prior.registry` name); the fit talks to it through that protocol only.
A prior without a hairstyle code (``none``: raw points) skips stage 2 and
starts stage 3 from its own initial codes, without the trust region.
``run.mode`` selects the variants the benchmark compares: ``"full"`` (all
stages) and ``"hairstyle"`` (stage 3 skipped: the hairstyle code alone); the
prior-free baseline is the prior ``"none"``.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from prior import GroomfitError
from prior.formats.common import write_bytes_atomic
from recon import stages
from recon.config import FitConfig, preset_config
from recon.optimise import CHECKPOINT_VERSION, Checkpoints, RunState
from recon.run_folder import RunFolder

__all__ = ["STAGES", "FitResult", "reconstruct"]

STAGES = ("load", "align", "geometry", "hairstyle", "strands", "densify", "dense_fit", "export")


@dataclass
class FitResult:
    """What :func:`reconstruct` produced: ``paths`` (name -> file), the
    ``metrics`` written to ``metrics.json``, and the dense groom's strand count."""

    out_dir: Path
    paths: dict[str, Path]
    metrics: dict
    strands: int


def reconstruct(
    capture_dir: str | Path,
    out_dir: str | Path,
    config: FitConfig | None = None,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    on_step: Callable[[str, int], None] | None = None,
) -> FitResult:
    """Reconstruct the groom of the capture in ``capture_dir`` into ``out_dir``.

    Args:
        capture_dir: a capture folder (:func:`recon.capture.load_capture`).
        out_dir: where outputs and checkpoints go (created).
        config: settings (default: the ``fast`` preset).
        resume: continue the run whose checkpoints are in ``out_dir``; with
            the same settings the result equals an uninterrupted run.
        overwrite: start afresh even if ``out_dir`` holds a run.
        progress: progress bars and stage lines on stderr.
        on_step: called as ``on_step(stage, step)`` before every optimisation
            step (tests use it to interrupt a run).

    Returns:
        a :class:`FitResult`.

    Raises:
        GroomfitError: bad capture, a run in ``out_dir`` without ``resume`` /
        ``overwrite``, or a checkpoint made with other settings.
    """
    cfg = (config or preset_config()).validate()
    # scatter/index backward passes are not bit-reproducible by default; a resumed
    # run must equal an uninterrupted one
    previous = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True, warn_only=torch.device(cfg.run.device).type != "cpu")
    try:
        return _reconstruct(capture_dir, out_dir, cfg, resume, overwrite, progress, on_step)
    finally:
        torch.use_deterministic_algorithms(previous)


def _open_run(capture_dir, out: Path, cfg: FitConfig, resume, overwrite, progress, on_step):
    """Check the run folder, load the capture and the prior, then (and only
    then: bad input leaves ``out`` untouched) start or resume the run state."""
    from prior.registry import load_prior
    from recon.capture import load_capture

    if out.exists() and not out.is_dir():
        raise GroomfitError(f"{out}: exists and is not a folder")
    if out.resolve() == Path(capture_dir).resolve():
        raise GroomfitError("the output folder must not be the capture folder")
    ckpt, folder = Checkpoints(out), RunFolder(out)
    if ckpt.exists() and not (resume or overwrite):
        raise GroomfitError(
            f"{out} holds a reconstruction; pass --resume to continue it or --overwrite to start again"
        )
    folder.check_writable(overwrite)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        capture = load_capture(capture_dir, auto_masks=cfg.run.auto_masks)
    for w in caught:  # shown as usual, and kept for metrics.json
        warnings.warn(w.message, w.category, stacklevel=3)
    prior = load_prior(cfg.run.prior, device=str(torch.device(cfg.run.device)))
    if cfg.run.mode == "hairstyle" and prior.hairstyle_size == 0:
        raise GroomfitError(f"the prior {prior.name!r} has no hairstyle code; use --mode full")
    where = str(Path(capture_dir).resolve())
    if resume and ckpt.exists():
        state = ckpt.load_state()
        if state["config"] != cfg.to_dict() or state["capture"] != where:
            raise GroomfitError(
                f"{out}: the checkpoint was made with other settings or another capture; "
                "rerun with the same ones, or --overwrite"
            )
    else:
        folder.clear()
        state = {"version": CHECKPOINT_VERSION, "capture": where, "config": cfg.to_dict(),
                 "done": [], "history": {}, "seconds": {}, "stage": None, "step": 0}  # fmt: skip
    state["warnings"] = [str(w.message) for w in caught]
    folder.claim("checkpoints")
    run = RunState(out, state, progress, on_step)
    run.save()
    return capture, prior, folder, run


def _reconstruct(capture_dir, out_dir, cfg: FitConfig, resume, overwrite, progress, on_step):
    out = Path(out_dir)
    t0 = time.perf_counter()
    capture, prior, folder, run = _open_run(capture_dir, out, cfg, resume, overwrite, progress,
                                            on_step)  # fmt: skip
    torch.manual_seed(cfg.run.seed)
    device = torch.device(cfg.run.device)

    views = stages.load_views(capture, cfg.run.max_image_size)  # (0)
    folder.claim("orient")
    orients = stages.orientations(views, out / "orient", progress=progress, reuse=run.done("load"))
    if not run.done("load"):
        run.finish("load", t0)
    t0 = time.perf_counter()  # (1)
    folder.claim("head_transform.json")
    align = stages.alignment(capture, out, cfg.run.seed, reuse=run.done("align"))
    if not run.done("align"):
        run.finish("align", t0, alignment={"method": align.method, "cost": float(align.cost)})
    head = prior.head
    t0, geo = time.perf_counter(), None  # (1b)
    grow = cfg.dense.grow and _can_grow(views, cfg, run)
    if cfg.objective.geometry or grow:
        folder.claim("geometry")
        geo = stages.geometry(views, orients, align, head, out, run, cfg.run.export_frame)
        if not run.done("geometry"):
            summary = {"points": len(geo.points), "voxels": int(geo.volume.occupied.sum()),
                       "view_agreement": [round(float(a), 4) for a in geo.view_agreement]}  # fmt: skip
            run.finish("geometry", t0, geometry=summary)
    elif not run.done("geometry"):
        run.finish("geometry", t0, skipped="--no-geometry", geometry=None)
    terms = geo if cfg.objective.geometry else None  # --grow alone needs no 3D terms
    agreement = geo.view_agreement if geo is not None else None
    objective = stages.objective(views, orients, align, head, cfg, device, terms, agreement)

    u = None  # (2)
    if prior.hairstyle_size > 0:
        t0 = time.perf_counter()
        u = stages.fit_hairstyle(prior, objective, cfg, run, geo)
        if not run.done("hairstyle"):
            run.finish("hairstyle", t0)
    t0 = time.perf_counter()  # (3)
    latents, present = stages.fit_strands(prior, objective, u, cfg, run)
    with torch.no_grad():
        guides = prior.decode_strands(latents[None])[0]
        present, pruned = stages.prune_outside(guides, present, objective,
                                               cfg.steps.prune_outside)  # fmt: skip
        final_total, final_terms = objective(guides, present)
    if not run.done("strands"):
        run.finish("strands", t0, pruned_guides=pruned, final_terms=final_terms,
                   final_loss=round(float(final_total), 5))  # fmt: skip

    folder.claim("groom.data")
    dense = _densify_and_fit(prior, guides, present, objective, align, geo if grow else None, cfg,
                             run, out)  # (4, 5)  # fmt: skip

    t0 = time.perf_counter()  # (6)
    folder.claim("groom.usd", "groom.abc", "guides.usd", "codes.safetensors", "metrics.json")
    if cfg.run.report:
        folder.claim("report.html", "report")
    frame = cfg.run.export_frame
    guides_out = stages.to_output(guides[present].cpu().numpy(), align, frame)
    paths = {"groom_data": out / "groom.data"}
    paths.update(stages.export(out, dense, guides_out, prior.codes(u, latents, present), cfg,
                               align))  # fmt: skip
    metrics = _metrics(run.state, cfg, len(dense), int(present.sum()), align)
    if cfg.run.report:
        metrics["views"] = stages.report(out, views, orients, dense, align, head, cfg, metrics,
                                         run.state["history"], geo)  # fmt: skip
        paths["report"] = out / "report.html"
    run.finish("export", t0)
    metrics["seconds"] = round(sum(run.state["seconds"].values()), 3)
    metrics["stages"] = {
        k: {"seconds": v, "loss": (run.state["history"].get(k) or [None])[-1]}
        for k, v in run.state["seconds"].items()
    }
    paths["metrics"] = out / "metrics.json"
    write_bytes_atomic(paths["metrics"], [(json.dumps(metrics, indent=1) + "\n").encode()])
    return FitResult(out, paths, metrics, len(dense))


def _densify_and_fit(prior, guides, present, objective, align, geo, cfg: FitConfig,
                     run: RunState, out: Path) -> np.ndarray:  # fmt: skip
    """Stages 4, 5 and 5b: the dense groom ``(N, 100, 3)`` in the export frame,
    written to ``groom.data``. With the dense fit on, stage 4 keeps its groom in
    ``checkpoints/densified.safetensors`` and stage 5 writes ``groom.data``; a
    finished stage is read back instead of redone. With ``--grow`` the stage
    that writes ``groom.data`` grows strands through the line field of ``geo``
    first (:func:`recon.geometry.growth.grow_strands`)."""
    from prior.formats import read_curves, write_curves
    from recon.dense_fit import fit_dense, root_uv_of

    t0 = time.perf_counter()
    dense_path = out / "groom.data"
    fit = cfg.run.mode == "full" and cfg.dense.dense_steps > 0
    dense_out, densified = None, None
    if run.done("dense_fit" if fit else "densify") and dense_path.is_file():
        dense_out = read_curves(dense_path).points.reshape(-1, 100, 3)
        run.ckpt.remove("densified")  # stage 5 finished, but a kill may have come before
    elif fit and run.done("densify"):
        saved = run.ckpt.load_tensors("densified", {"points": (-1, 100, 3), "root_uv": (-1, 2)})
        if saved is not None:
            densified = saved["points"], saved["root_uv"]
    if dense_out is None and densified is None:
        dense, report = stages.densify(prior, guides, present, cfg.densify, run)
        if fit:
            uv = (
                dense.root_uv if dense.root_uv is not None else root_uv_of(dense.points, prior.head)
            )
            densified = dense.points.float().cpu(), uv.float().cpu()
            run.ckpt.save_tensors("densified", {"points": densified[0], "root_uv": densified[1]})
        else:
            grown = _in_masks(_grown(dense.points.numpy(), geo, prior.head, cfg, run), objective,
                            cfg, run)  # fmt: skip
            dense_out = stages.to_output(grown, align, cfg.run.export_frame)
            write_curves(dense_path, stages.curves(dense_out.astype(np.float32)))
        run.finish("densify", t0, densify={k: v for k, v in report.items() if k != "config"})
        del dense  # ~180 MB; stage 5 holds its own reference

    t0 = time.perf_counter()
    if densified is not None:
        moved, summary = fit_dense(*densified, objective, cfg, prior.head, run)
        del densified
        moved = _in_masks(_grown(moved, geo, prior.head, cfg, run), objective, cfg, run)
        dense_out = stages.to_output(moved, align, cfg.run.export_frame)
        del moved
        write_curves(dense_path, stages.curves(dense_out.astype(np.float32)))
        run.finish("dense_fit", t0, dense_fit=summary)
        run.ckpt.remove("densified")  # 185 MB, done with
    elif not run.done("dense_fit"):
        why = "--dense-steps 0" if cfg.run.mode == "full" else f"{cfg.run.mode} mode"
        run.finish("dense_fit", t0, skipped=why, dense_fit=None)
    return dense_out


def _can_grow(views, cfg: FitConfig, run: RunState) -> bool:
    """Whether stage 5b can run: the line field needs views that agree on a point
    (stage 1b's ``min_inliers``). When it cannot, the fit goes on without it
    and says so (``--geometry``, asked for by name, fails instead)."""
    from recon.geometry import GeometryConfig

    need = GeometryConfig().min_inliers
    if len(views) >= need or cfg.objective.geometry:
        return True
    _warn(run, f"{len(views)} view(s): growing strands through the 3D line field needs at "
               f"least {need}; stage 5b is skipped")  # fmt: skip
    return False


def _warn(run: RunState, message: str) -> None:
    """A warning shown as usual and kept for metrics.json."""
    warnings.warn(message, stacklevel=3)
    if message not in run.state["warnings"]:
        run.state["warnings"].append(message)


def _grown(points: np.ndarray, geo, head, cfg: FitConfig, run: RunState) -> np.ndarray:
    """``points (N, 100, 3)`` (fit frame) after stage 5b when it is on (``geo``
    is None when it cannot run)."""
    if not cfg.dense.grow or geo is None:
        return points
    if not len(geo.points):
        _warn(run, "the 3D line field found no points: stage 5b (growing strands) is skipped")
        return points
    from recon.geometry.growth import grow_strands

    t0 = time.perf_counter()
    grown, summary = grow_strands(points, geo, head, penetration=cfg.densify.refine.penetration,
                                  progress=lambda m: run.log(f"[grow] {m}"))  # fmt: skip
    run.state["growth"] = {**summary, "seconds": round(time.perf_counter() - t0, 3)}
    run.log(f"[grow] {summary['grown']} of {summary['strands']} strands grown through the "
            f"line field")  # fmt: skip
    return grown


def _in_masks(points: np.ndarray, objective, cfg: FitConfig, run: RunState) -> np.ndarray:
    """``points (N, 100, 3)`` (template frame) after stage 5c: each strand
    partly outside the hair masks fitted into them (``--snap-steps``:
    :func:`recon.silhouette.fit_to_masks`), then those still outside dropped
    (``--carve``: :func:`recon.silhouette.carve_strands`)."""
    from recon.silhouette import carve_strands, fit_to_masks

    if cfg.dense.snap_steps > 0:
        points, summary = fit_to_masks(points, objective, steps=cfg.dense.snap_steps,
                                       lr=cfg.dense.lr_snap, knots=cfg.dense.dense_knots,
                                       progress=lambda m: run.log(f"[snap] {m}"))  # fmt: skip
        run.state["snap"] = summary
        run.log(f"[snap] {summary['fitted']} of {summary['strands']} strands fitted into the "
                f"hair masks (moved {summary['moved_mm']['median']} mm, median)")  # fmt: skip
    if cfg.dense.carve >= 1.0:
        return points
    t0 = time.perf_counter()
    kept, summary = carve_strands(points, objective, cfg.dense.carve)
    run.state["carve"] = {**summary, "seconds": round(time.perf_counter() - t0, 3)}
    if summary["every_strand_carved"]:
        _warn(run, "stage 5c: the hair masks carve away every strand (is the head alignment "
                   "or the calibration wrong?); all are kept")  # fmt: skip
    run.log(f"[carve] {summary['dropped']} of {summary['strands']} strands lie outside the hair "
            f"masks and are dropped")  # fmt: skip
    return kept


def _metrics(state: dict, cfg: FitConfig, strands: int, guides: int, align) -> dict:
    return {
        "capture": state["capture"],
        "prior": cfg.run.prior,
        "mode": cfg.run.mode,
        "preset": cfg.preset,
        "seed": cfg.run.seed,
        "strands": strands,
        "guides": guides,
        "pruned_guides": state.get("pruned_guides", 0),
        "export_frame": cfg.run.export_frame,
        "alignment": {**state.get("alignment", {}), "scale": float(align.scale)},
        "geometry": state.get("geometry"),
        "growth": state.get("growth"),
        "snap": state.get("snap"),
        "carve": state.get("carve"),
        "hairstyle_candidates": state.get("hairstyle_candidates"),
        "final_terms": state.get("final_terms"),
        "densify": state.get("densify"),
        "dense_fit": state.get("dense_fit"),
        "history": state["history"],
        "warnings": state.get("warnings", []),
    }
