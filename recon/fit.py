"""The reconstruction: a capture folder in, a dense groom and its report out.

Stages (SPEC §3.9), each checkpointed in ``OUT/checkpoints/`` so that
:func:`reconstruct` with ``resume=True`` continues after a crash or a kill:

0. ``load``      -- read the capture, resize to ``max_image_size``, compute
   orientation maps (saved in ``OUT/orient/``).
1. ``align``     -- place the template head in the capture (``OUT/head_transform.json``;
   a ``head_transform.json`` in the capture overrides the solver).
2. ``hairstyle`` -- the hairstyle code h: the best of ``candidates`` prior
   samples and the encoded grooms of the procedural bank (every recipe of
   the prior's training data, see :func:`hairstyle_bank`) under the image
   loss with coverage weighted as much as spilling outside the masks
   (``candidate_coverage_weight``), then gradient descent on h.
3. ``strands``   -- the per-guide strand codes (the latent-map at the scalp
   texels), initialised from h's decoding; then guides whose strands fall
   mostly outside the hair masks are marked bald.
4. ``densify``   -- guides -> ~150K strands (:mod:`prior.densify` upsampling +
   :mod:`prior.refine`); the dense groom is written as ``groom.data`` (with
   the dense fit on: kept in ``checkpoints/densified.safetensors`` for stage 5).
5. ``dense_fit`` -- optional (``dense_steps > 0``, full mode): a smooth
   displacement field over the scalp and along the strands
   (:mod:`recon.dense_fit`) fitted to the images on sampled dense strands,
   applied to all of them; ``groom.data`` is then the moved groom.
6. ``export``    -- ``groom.usd`` (+ ``groom.abc`` with the Alembic extra),
   ``guides.usd``, ``codes.safetensors``, ``metrics.json``, ``report.html``.

The fit runs in the template head frame: the cameras are re-expressed there
(:meth:`recon.align.HeadAlignment.head_frame_cameras`), the prior decodes
there, and the outputs are mapped back to the capture frame (or written in the
head frame with ``export_frame="head"``).

The prior is any :class:`prior.protocol.Prior` (``FitConfig.prior``, a
:mod:`prior.registry` name); the fit talks to it through that protocol only.
A prior without a hairstyle code (``none``: raw points) skips stage 2 and
starts stage 3 from its own initial codes, without the trust region.

Objective per view ``v`` (:mod:`recon.losses`): orientation of the front
layer of strands against the measured orientation field, outside-the-mask
distance of every point the head does not hide, coverage of the mask;
combined over views by :func:`recon.losses.robust_view_mean`; plus the head
penetration penalty and the prior's own terms. ``mode`` selects the variants
the benchmark compares: ``"full"`` (all stages) and ``"hairstyle"`` (stage 3
skipped: the hairstyle code alone); the prior-free baseline is the prior
``"none"``.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from prior import GroomfitError
from prior.densify import FRAMES, METHODS
from prior.refine import RefineConfig
from recon.losses import (
    coverage_loss,
    orientation_loss,
    outside_loss,
    penetration_loss,
    robust_view_mean,
)
from recon.project import (
    ViewMaps,
    nearest_points,
    orientation_field,
    project,
    sample_maps,
    visibility,
)

__all__ = [
    "STAGES",
    "PRESETS",
    "FitConfig",
    "FitResult",
    "Objective",
    "hairstyle_bank",
    "reconstruct",
]

STAGES = ("load", "align", "hairstyle", "strands", "densify", "dense_fit", "export")
CHECKPOINT_VERSION = 2  # 2: stage 5 (dense_fit) and the stored base learning rates


@dataclass
class FitConfig:
    """Settings of a reconstruction (``preset`` picks the step counts).

    Loss weights multiply terms in these units: orientation ``sin²`` (0..1),
    outside and coverage distances in pixels of a 512-pixel image (Huber),
    penetration in mm², drift in cm². The prior's own terms (‖h‖², ‖z‖²,
    smoothness) carry the prior's weights (e.g. :class:`prior.model.GroomPrior`'s
    arguments). Stage 3 runs ``round(strand_steps * prior.strand_steps_scale)``
    steps: the ``none`` prior's 3.125 gives 250 (fast) and 781 (quality).
    """

    preset: str = "fast"
    prior: str = "groomgen"  # prior.registry name: groomgen, spatial-vae, freq-pca, none, ...
    mode: str = "full"  # "full" or "hairstyle" (stage 3 skipped: the hairstyle code only)
    seed: int = 0
    device: str = "cpu"
    max_image_size: int = 512  # views are downscaled so the long side fits
    candidates: int = 64  # prior samples tried as the initial h
    bank: bool = True  # also try the encoded procedural-groom bank
    # the candidates are ranked by the objective with this coverage weight: with
    # the fitting weight a short groom, inside every hair mask, would beat the
    # long groom that fills them
    candidate_coverage_weight: float = 0.2
    hairstyle_steps: int = 60
    strand_steps: int = 80  # x the prior's strand_steps_scale (the 'none' prior: 250)
    lr_hairstyle: float = 0.05  # Adam, h in standard units
    lr_strands: float | None = None  # Adam, per-guide codes (None: the prior's strand_lr)
    point_stride: int = 3  # every 3rd of the 100 points of a strand enters the losses
    interpolate: int = 2  # image terms also see guides bilinearly upsampled x this (0: guides only)
    coverage_pixels: int = 800  # sampled mask pixels per view
    orientation_weight: float = 1.0
    outside_weight: float = 0.2
    coverage_weight: float = 0.005
    penetration_weight: float = 0.01  # (the prior terms' weights belong to each prior)
    anchor_weight: float = 0.05  # drift from each stage's start, per cm² (a trust region)
    prune_outside: float = 0.6  # guides with this fraction of points outside the masks go bald
    checkpoint_every: int = 25
    # densify: "neural", "bilinear" or "nearest"; bilinear, which the committed
    # benchmark tables (benchmarks/RESULTS.md, PRIORS.md) were made with
    upsample: str = "bilinear"
    upsample_frame: str = "scalp"  # densify: "scalp" or "global" (prior.densify)
    # stage 5, the dense fit (recon.dense_fit; full mode only): 0 steps = off
    dense_steps: int = 0
    dense_strands: int = 3000  # dense strands sampled per step
    dense_resolution: tuple[int, int] = (48, 64)  # the displacement field's scalp grid
    dense_knots: int = 6  # its knots along the strand
    lr_dense: float = 0.35  # Adam, field in cm; cosine decay to 0 over the steps
    dense_smooth_weight: float = 0.03  # field_smoothness, per cm²
    auto_masks: bool = False  # estimate missing hair masks (approximate, GrabCut)
    refine: RefineConfig = field(default_factory=RefineConfig)
    export_frame: str = "capture"  # or "head" (template frame, metres)
    report: bool = True

    def validate(self) -> FitConfig:
        if self.preset not in PRESETS:
            raise GroomfitError(f"preset must be one of {', '.join(PRESETS)}, not {self.preset!r}")
        if self.mode == "points":
            raise GroomfitError("mode 'points' is now the prior 'none' (--prior none)")
        if self.mode not in ("full", "hairstyle"):
            raise GroomfitError(f"mode must be full or hairstyle, not {self.mode!r}")
        from prior.registry import prior_names

        if self.prior not in prior_names():
            raise GroomfitError(f"unknown prior {self.prior!r}; known: {', '.join(prior_names())}")
        if self.export_frame not in ("capture", "head"):
            raise GroomfitError("export frame must be 'capture' or 'head'")
        if self.upsample not in METHODS or self.upsample_frame not in FRAMES:
            raise GroomfitError(f"upsample must be one of {', '.join(METHODS)} and its frame "
                                f"one of {', '.join(FRAMES)}")  # fmt: skip
        res = tuple(self.dense_resolution)
        if self.dense_strands < 1 or self.dense_knots < 1 or len(res) != 2 or min(res) < 2:
            raise GroomfitError("dense fit: strands and knots must be >= 1, the grid >= 2 x 2")
        for name in ("hairstyle_steps", "strand_steps", "candidates", "dense_steps"):
            if getattr(self, name) < 0:
                raise GroomfitError(f"{name.replace('_', '-')} must be >= 0")
        if self.candidate_coverage_weight < 0:
            raise GroomfitError("the candidate coverage weight must be >= 0")
        if self.max_image_size < 32:
            raise GroomfitError("max image size must be at least 32 pixels")
        if not 1 <= self.point_stride <= 33 or self.checkpoint_every < 1:
            raise GroomfitError("point stride must be 1..33 and checkpoint-every >= 1")
        if self.seed < 0:
            raise GroomfitError(f"seed must be >= 0, not {self.seed}")
        try:
            device = torch.device(self.device)
        except (RuntimeError, TypeError):
            raise GroomfitError(
                f"unknown device {self.device!r} (cpu, cuda, cuda:0, ...)"
            ) from None
        if device.type == "cuda":
            if not torch.cuda.is_available():
                raise GroomfitError(
                    f"device {self.device!r} asked for, but torch sees no CUDA device"
                )
            if device.index is not None and device.index >= torch.cuda.device_count():
                raise GroomfitError(
                    f"device {self.device!r}: torch sees {torch.cuda.device_count()} CUDA device(s)"
                )
        elif device.type != "cpu":
            raise GroomfitError(f"device {self.device!r}: only cpu and cuda are supported")
        self.refine.validate()
        return self

    def to_dict(self) -> dict:
        d = asdict(self)
        d["dense_resolution"] = list(d["dense_resolution"])  # as JSON gives it back
        d["refine"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in d["refine"].items()}
        return d


PRESETS: dict[str, dict] = {
    "fast": {},
    "quality": {
        "candidates": 256,
        "hairstyle_steps": 150,
        "strand_steps": 250,
        "point_stride": 2,
        "coverage_pixels": 2000,
        "dense_steps": 60,
    },
}


def preset_config(preset: str = "fast", **overrides) -> FitConfig:
    """A :class:`FitConfig` of ``preset`` with ``overrides`` applied."""
    if preset not in PRESETS:
        raise GroomfitError(f"preset must be one of {', '.join(PRESETS)}, not {preset!r}")
    if "seed" in overrides and "refine" not in overrides:
        overrides["refine"] = RefineConfig(seed=overrides["seed"])  # as `--seed` does
    return replace(FitConfig(preset=preset, **PRESETS[preset]), **overrides).validate()


@dataclass
class FitResult:
    """What :func:`reconstruct` produced: ``paths`` (name -> file), the
    ``metrics`` written to ``metrics.json``, and the dense groom's strand count."""

    out_dir: Path
    paths: dict[str, Path]
    metrics: dict
    strands: int


# ----------------------------------------------------------------------------- objective


class BilinearGuides:
    """Differentiable bilinear interpolation of guides onto a finer scalp map.

    The image terms see the groom as the densification will make it: a
    sparse set of 320 guides leaves gaps that the coverage term would
    otherwise close by spreading the guides apart. This is the bilinear
    upsampling of :func:`prior.densify.upsample` (scalp frame: neighbour
    displacements rotated to the dense texel's normal), precomputed for one
    baldness pattern so that it is a fixed linear map of the guide points.
    It leaves out densify's clearance lift (nonlinear; the fit's penetration
    term keeps the guides out of the head instead).

    Args:
        present: ``(T,)`` bool guides with hair.
        resolution: the finer map (default 48 x 64: ~4 strands per guide).
        head: the template head.
    """

    def __init__(self, present: torch.Tensor, resolution=(48, 64), head=None) -> None:
        from prior.densify import ROOT_OFFSET, minimal_rotations, neighbours

        nb = neighbours(tuple(resolution), head)
        dev = present.device
        on = nb.index >= 0
        idx = nb.index.clamp(min=0)
        here = present.cpu()[idx] & on
        bald = (nb.weights * (on & ~here)).sum(1) > 0.5
        keep = ~bald & here.any(1)
        w = nb.weights[keep] * here[keep]
        self.weights = (w / w.sum(1, keepdim=True).clamp(min=1e-12)).to(dev)
        self.index = idx[keep].to(dev)
        self.rot = minimal_rotations(nb.guide_normals[idx[keep]], nb.normals[keep][:, None]).to(dev)
        self.base = (nb.roots[keep] + ROOT_OFFSET * nb.normals[keep]).to(dev)

    def __len__(self) -> int:
        return len(self.base)

    def __call__(self, strands: torch.Tensor, points: torch.Tensor | None = None) -> torch.Tensor:
        """Guides ``(T, 100, 3)`` -> interpolated strands ``(K, P, 3)`` at the
        point indices ``points (P,)`` (default all 100)."""
        disp = strands - strands[:, :1]
        if points is not None:
            disp = disp[:, points]
        x = torch.einsum("kcij,kcpj->kcpi", self.rot.to(disp.dtype), disp[self.index])
        out = torch.einsum("kc,kcpi->kpi", self.weights.to(disp.dtype), x)
        return out + self.base.to(disp.dtype)[:, None]


class Objective:
    """The image + scene loss of a set of guide strands.

    Args:
        views: the per-view targets (fitting frame).
        scale: ``(3,)`` per-axis head scale: points of the template frame are
            multiplied by it before projection (see :class:`recon.align.HeadAlignment`).
        sdf: the template head's :class:`prior.sdf.SDFGrid`.
        cfg: weights and sampling.
    """

    def __init__(self, views: list[ViewMaps], scale: torch.Tensor, sdf, cfg: FitConfig) -> None:
        self.views, self.scale, self.sdf, self.cfg = views, scale, sdf, cfg
        self._interp: tuple[bytes, BilinearGuides] | None = None
        self.index = torch.arange(0, 100, cfg.point_stride)
        if self.index[-1] != 99:
            self.index = torch.cat([self.index, torch.tensor([99])])

    def view_terms(self, pts: torch.Tensor, view: ViewMaps) -> dict[str, torch.Tensor]:
        """Loss terms of one view for ``pts (n, l, 3)`` in the fitting frame."""
        n, k, _ = pts.shape
        h, w = view.size
        px = 512.0 / max(h, w)
        uv, z = project(pts.reshape(-1, 3), view.camera)
        unocc, front = visibility(uv, z, view.head_depth)
        out_d = sample_maps(view.outside[None], uv[unocc])[:, 0] * px
        seen_uv = uv[unocc]
        near = nearest_points(seen_uv, view.mask_pixels, h, w)
        terms = {
            "outside": outside_loss(out_d),
            "coverage": coverage_loss(seen_uv * px, view.mask_pixels * px, nearest=near),
        }
        uv2, f2 = uv.reshape(n, k, 2), front.reshape(n, k)
        seen = f2[:, 1:] & f2[:, :-1]
        a, b = uv2[:, :-1][seen], uv2[:, 1:][seen]
        if len(a):
            # per mask pixel, the nearest front segment: normalised by the pixels'
            # confidence (fixed), so hiding or dropping segments cannot lower it
            near = nearest_points(0.5 * (a + b), view.mask_pixels, h, w)
            s, wsum = orientation_loss((b - a)[near], view.pixel_field)
            terms["orientation"] = s / (wsum + 1e-6)
        else:
            terms["orientation"] = 0.5 + 0.0 * uv.sum()
        return terms

    def __call__(self, strands: torch.Tensor, present: torch.Tensor, interpolate: bool = True):
        """``strands (T, 100, 3)`` template frame, ``present (T,)`` bool ->
        ``(total, terms)``: the scalar loss and a dict of floats (per-term means
        over views, ``view_losses``, ``view_weights``). ``interpolate=False``
        scores the strands alone (dense strands, which need no upsampling)."""
        cfg = self.cfg
        pts = strands[present][:, self.index]
        if len(pts) == 0:
            raise GroomfitError("no guide strand left to fit (everything bald)")
        seen = pts
        if cfg.interpolate and interpolate:
            key = present.cpu().numpy().tobytes()
            if self._interp is None or self._interp[0] != key:
                res = (24 * cfg.interpolate, 32 * cfg.interpolate)
                self._interp = (key, BilinearGuides(present, res))
            seen = torch.cat([pts, self._interp[1](strands, self.index.to(strands.device))])
        fit_pts = seen * self.scale
        per_view, sums = [], {"orientation": 0.0, "outside": 0.0, "coverage": 0.0}
        for view in self.views:
            t = self.view_terms(fit_pts, view)
            per_view.append(
                cfg.orientation_weight * t["orientation"]
                + cfg.outside_weight * t["outside"]
                + cfg.coverage_weight * t["coverage"]
            )
            for k in sums:
                sums[k] += float(t[k].detach()) / len(self.views)
        losses = torch.stack(per_view)
        image, weights = robust_view_mean(losses)
        pen = penetration_loss(self.sdf(pts[:, 1:].reshape(-1, 3)))
        total = image + cfg.penetration_weight * pen
        terms = dict(sums, image=float(image.detach()), penetration=float(pen.detach()))
        terms["view_losses"] = [round(float(x), 5) for x in losses.detach()]
        terms["view_weights"] = [round(float(x), 4) for x in weights]
        return total, terms


def candidate_score(objective: Objective, strands: torch.Tensor, present: torch.Tensor) -> float:
    """The rank of a starting hairstyle (lower is better): ``objective`` on
    ``strands (T, 100, 3)`` / ``present (T,)`` with coverage weighted
    ``candidate_coverage_weight`` instead of the fitting weight, so that mask
    left uncovered costs as much as hair outside it; ``inf`` when all bald."""
    if not bool(present.any()):
        return float("inf")
    cfg = objective.cfg
    total, terms = objective(strands, present)
    return float(total) + (cfg.candidate_coverage_weight - cfg.coverage_weight) * terms["coverage"]


# ----------------------------------------------------------------------------- the bank


def hairstyle_bank(prior, seeds_per_category: int = 2, progress: bool = False) -> torch.Tensor:
    """``(R * seeds, H)`` hairstyle codes (the prior's standard units) of the
    procedural training grooms (every recipe, training seeds ``0 ..
    seeds_per_category - 1``), encoded by ``prior.encode_guides``; cached in the
    groomfit cache folder, keyed by ``prior.fingerprint()``."""
    from prior.head import cache_dir
    from prior.synth import RECIPES, generate

    key = hashlib.sha256(prior.fingerprint().encode()).hexdigest()[:12]
    path = cache_dir() / f"hairstyle_bank_{prior.name}_{seeds_per_category}_{key}.npy"
    if path.exists():
        try:
            return torch.from_numpy(np.load(path))
        except (OSError, ValueError):
            pass  # a damaged cache is rebuilt
    lookup = {(int(r), int(c)): i for i, (r, c) in enumerate(prior.texels.cpu().numpy())}
    codes = []
    from tqdm import tqdm

    jobs = [(c, s) for c in RECIPES for s in range(seeds_per_category)]
    for category, seed in tqdm(jobs, desc="prior bank", unit="groom", disable=not progress):
        g = generate(category, seed, roots="guide")
        strands = prior.roots.cpu()[:, None, :].repeat(1, 100, 1).clone()
        present = torch.zeros(len(prior.texels), dtype=torch.bool)
        idx = torch.tensor([lookup[(int(r), int(c))] for r, c in g.texels])
        strands[idx] = g.strands.points
        present[idx] = True
        with torch.no_grad():
            dev = prior.roots.device
            codes.append(prior.encode_guides(strands[None].to(dev), present[None].to(dev)).cpu())
    bank = torch.cat(codes).float()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}.npy")
    np.save(tmp, bank.numpy())
    os.replace(tmp, path)
    return bank


# ----------------------------------------------------------------------------- checkpoints


OUTPUTS = (
    "checkpoints", "orient", "report", "head_transform.json", "groom.data", "groom.usd",
    "groom.abc", "guides.usd", "codes.safetensors", "metrics.json", "report.html", "demo.json",
)  # fmt: skip
"""What a run writes in its output folder (a fresh start removes these, nothing else)."""


def _remove_outputs(out: Path) -> None:
    import shutil

    for name in OUTPUTS:
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


class _Checkpoints:
    """``OUT/checkpoints/state.json`` (progress, config, history) plus one
    safetensors file per optimisation stage (parameters + Adam state)."""

    def __init__(self, out: Path) -> None:
        self.dir = out / "checkpoints"
        self.state_path = self.dir / "state.json"

    def exists(self) -> bool:
        return self.state_path.is_file()

    def load_state(self) -> dict:
        try:
            state = json.loads(self.state_path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise GroomfitError(f"{self.state_path}: unreadable checkpoint ({e})") from None
        if state.get("version") != CHECKPOINT_VERSION:
            raise GroomfitError(f"{self.state_path}: checkpoint of another groomfit version")
        return state

    def save_state(self, state: dict) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        tmp = self.state_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(state, indent=1) + "\n")
        os.replace(tmp, self.state_path)

    def save_tensors(self, name: str, tensors: dict[str, torch.Tensor]) -> None:
        from safetensors.torch import save_file

        self.dir.mkdir(parents=True, exist_ok=True)
        path = self.dir / f"{name}.safetensors"
        tmp = path.with_suffix(".tmp")
        save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp))
        os.replace(tmp, path)

    def load_tensors(self, name: str) -> dict[str, torch.Tensor] | None:
        from safetensors.torch import load_file

        path = self.dir / f"{name}.safetensors"
        return load_file(str(path)) if path.is_file() else None


def _adam_tensors(opt: torch.optim.Adam, param: torch.Tensor) -> dict[str, torch.Tensor]:
    st = opt.state.get(param, {})
    if not st:
        return {}
    return {
        "adam_step": st["step"].reshape(1).float(),
        "adam_m": st["exp_avg"],
        "adam_v": st["exp_avg_sq"],
    }


def _restore_adam(opt: torch.optim.Adam, param: torch.Tensor, saved: dict) -> None:
    if "adam_m" in saved:
        opt.state[param] = {
            "step": saved["adam_step"].reshape(()).to(torch.float32),
            "exp_avg": saved["adam_m"].to(param.device),
            "exp_avg_sq": saved["adam_v"].to(param.device),
        }


# ----------------------------------------------------------------------------- stages


def _log(progress: bool, line: str) -> None:
    if progress:
        import sys

        print(line, file=sys.stderr, flush=True)


def _resized_views(capture, max_size: int):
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


def _orientations(views, out: Path, progress: bool, reuse: bool):
    """Orientation maps of every view (from ``out/orient`` with ``reuse``)."""
    from recon.orientation import load_orientation, orientation_maps, save_orientation

    folder = out / "orient"
    folder.mkdir(parents=True, exist_ok=True)
    result = []
    from tqdm import tqdm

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


def _alignment(capture, out: Path, seed: int, reuse: bool):
    from recon.align import align_head, load_head_alignment, save_head_transform

    saved = out / "head_transform.json"
    if reuse and saved.is_file():
        return load_head_alignment(saved)
    if (capture.root / "head_transform.json").is_file():
        alignment = load_head_alignment(capture.root / "head_transform.json")
    else:
        alignment = align_head(
            points=capture.points,
            masks=[v.mask for v in capture.views] if capture.points is None else None,
            cameras=capture.cameras,
            seed=seed,
        )
    save_head_transform(saved, alignment)
    return alignment


def _view_maps(views, orientations, alignment, head, cfg: FitConfig, device) -> list[ViewMaps]:
    import cv2

    cams = alignment.head_frame_cameras([v.camera for v in views])
    scale = torch.as_tensor(alignment.per_axis_scale, dtype=torch.float64)
    verts = torch.from_numpy(np.asarray(head.mesh.vertices)) * scale
    faces = torch.from_numpy(np.asarray(head.mesh.faces))
    rng = np.random.default_rng([cfg.seed, 11])
    maps = []
    from recon.project import head_depth

    for v, cam, (theta, conf) in zip(views, cams, orientations, strict=True):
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


def _optimise(
    name: str,
    param: torch.Tensor,
    loss_fn: Callable[[torch.Tensor, int], tuple[torch.Tensor, dict]],
    steps: int,
    lr: float,
    ckpt: _Checkpoints,
    state: dict,
    progress: bool,
    on_step: Callable[[str, int], None] | None,
    decay: bool = False,
) -> torch.Tensor:
    """Adam on ``param`` for ``steps`` steps (``loss_fn(param, step)``), checkpointing every
    ``checkpoint_every`` steps into ``ckpt`` (``name``); resumes from there.
    A non-finite loss or parameter reverts the step and halves the learning rate.
    ``decay``: the learning rate follows a cosine from ``lr`` to 0 over the steps
    (stochastic losses: the last steps average the noise out rather than add it)."""
    import math

    from tqdm import tqdm

    every = state["config"]["checkpoint_every"]
    param = param.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([param], lr=lr)
    start = 0
    saved = ckpt.load_tensors(name)
    hist = state["history"].setdefault(name, [])
    if saved is not None:
        with torch.no_grad():
            param.copy_(saved["param"].to(param.device))
        _restore_adam(opt, param, saved)
        start = int(saved["step"].item())
        for group in opt.param_groups:
            group["lr"] = float(saved["lr"].item())
        del hist[start:]
    bad = 0
    base = opt.param_groups[0]["lr"]  # halved on a non-finite step; the schedule scales it
    bar = tqdm(total=steps, initial=start, desc=name, unit="step", disable=not progress)
    for step in range(start, steps):
        if on_step is not None:
            on_step(name, step)
        for group in opt.param_groups:
            group["lr"] = base * (0.5 * (1.0 + math.cos(math.pi * step / steps)) if decay else 1.0)
        last = param.detach().clone()
        opt.zero_grad(set_to_none=True)
        loss, _ = loss_fn(param, step)
        ok = bool(torch.isfinite(loss))
        if ok:
            loss.backward()
            ok = param.grad is not None and bool(torch.isfinite(param.grad).all())
        if ok:
            opt.step()
            ok = bool(torch.isfinite(param).all())
        if not ok:
            bad += 1
            with torch.no_grad():
                param.copy_(last)
            base *= 0.5
            if bad > 5:
                raise GroomfitError(
                    f"stage {name}: the loss keeps turning NaN/inf; check the capture"
                )
        hist.append(round(float(loss.detach()), 6))
        bar.update(1)
        bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
        if (step + 1) % every == 0 or step + 1 == steps:
            tensors = {
                "param": param,
                "step": torch.tensor([step + 1]),
                "lr": torch.tensor([base], dtype=torch.float64),
            }
            ckpt.save_tensors(name, {**tensors, **_adam_tensors(opt, param)})
            state["stage"], state["step"] = name, step + 1
            ckpt.save_state(state)
    bar.close()
    return param.detach()


def _drift(strands: torch.Tensor, anchor: torch.Tensor) -> torch.Tensor:
    """Mean squared distance (cm²) between strand points and the stage's
    starting strands ``(T, 100, 3)``: a trust region around the initialisation."""
    return ((strands - anchor) * 100.0).square().sum(-1).mean()


def _to_output(points: np.ndarray, alignment, frame: str) -> np.ndarray:
    if frame == "head":
        return np.asarray(points, dtype=np.float64)
    return alignment.to_capture(points)


def _curves(points: np.ndarray):
    from prior.strands import Curves

    n, length, _ = points.shape
    return Curves(points.reshape(-1, 3), np.full(n, length))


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
    torch.use_deterministic_algorithms(True, warn_only=torch.device(cfg.device).type != "cpu")
    try:
        return _reconstruct(capture_dir, out_dir, cfg, resume, overwrite, progress, on_step)
    finally:
        torch.use_deterministic_algorithms(previous)


def _reconstruct(
    capture_dir, out_dir, cfg: FitConfig, resume, overwrite, progress, on_step
) -> FitResult:
    from prior.formats import write_curves
    from prior.registry import load_prior
    from recon.capture import load_capture

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise GroomfitError(f"{out}: exists and is not a folder")
    if out.resolve() == Path(capture_dir).resolve():
        raise GroomfitError("the output folder must not be the capture folder")
    ckpt = _Checkpoints(out)
    if ckpt.exists() and not (resume or overwrite):
        raise GroomfitError(
            f"{out} holds a reconstruction; pass --resume to continue it or --overwrite to start again"
        )
    t_load = time.perf_counter()
    # bad input stops here, before out/ is touched
    capture = load_capture(capture_dir, auto_masks=cfg.auto_masks)
    device = torch.device(cfg.device)
    prior = load_prior(cfg.prior, device=str(device))
    if cfg.mode == "hairstyle" and prior.hairstyle_size == 0:
        raise GroomfitError(f"the prior {prior.name!r} has no hairstyle code; use --mode full")
    if resume and ckpt.exists():
        state = ckpt.load_state()
        if state["config"] != cfg.to_dict() or state["capture"] != str(Path(capture_dir).resolve()):
            raise GroomfitError(
                f"{out}: the checkpoint was made with other settings or another capture; "
                "rerun with the same ones, or --overwrite"
            )
    else:
        _remove_outputs(out)
        state = {
            "version": CHECKPOINT_VERSION,
            "capture": str(Path(capture_dir).resolve()),
            "config": cfg.to_dict(),
            "done": [],
            "history": {},
            "seconds": {},
            "stage": None,
            "step": 0,
        }
    out.mkdir(parents=True, exist_ok=True)
    ckpt.save_state(state)
    torch.manual_seed(cfg.seed)

    def finish(stage: str, t0: float, skipped: str = "", **extra) -> None:
        if stage not in state["done"]:  # a resumed, finished stage keeps its time
            state["seconds"][stage] = round(
                state["seconds"].get(stage, 0.0) + time.perf_counter() - t0, 3
            )
            state["done"].append(stage)
        state.update(extra)
        ckpt.save_state(state)
        if skipped:
            _log(progress, f"[{stage}] skipped ({skipped})")
        else:
            _log(progress, f"[{stage}] done in {state['seconds'][stage]:.1f} s")

    # (0) load + orientation
    t0 = t_load
    views = _resized_views(capture, cfg.max_image_size)
    orientations = _orientations(views, out, progress, reuse="load" in state["done"])
    if "load" not in state["done"]:
        finish("load", t0)

    # (1) head alignment
    t0 = time.perf_counter()
    alignment = _alignment(capture, out, cfg.seed, reuse="align" in state["done"])
    if "align" not in state["done"]:
        finish("align", t0, alignment={"method": alignment.method, "cost": float(alignment.cost)})

    head = prior.head
    vmaps = _view_maps(views, orientations, alignment, head, cfg, device)
    scale = torch.as_tensor(alignment.per_axis_scale, dtype=torch.float32, device=device)
    objective = Objective(vmaps, scale, head.sdf.to(device), cfg)

    # (2) hairstyle code
    u = None
    if prior.hairstyle_size > 0:
        t0 = time.perf_counter()
        init = ckpt.load_tensors("hairstyle_init")
        if init is None:
            cands = [prior.hairstyle_candidates(cfg.seed, cfg.candidates)] if cfg.candidates else []
            cands.append(torch.zeros(1, prior.hairstyle_size, device=device))  # the mean
            if cfg.bank:
                cands.append(hairstyle_bank(prior, progress=progress).to(device))
            cands = torch.cat(cands)
            scores = []
            with torch.no_grad():
                for i in range(0, len(cands), 16):
                    g = prior.decode_hairstyle(cands[i : i + 16])
                    for s, p in zip(g.strands, g.present, strict=True):
                        scores.append(candidate_score(objective, s, p))
            best = int(np.argmin(scores))
            u0 = cands[best][None]
            ckpt.save_tensors("hairstyle_init", {"u": u0})
            state["hairstyle_candidates"] = {
                "tried": len(scores),
                "best": best,
                "best_score": round(scores[best], 5),
            }
            ckpt.save_state(state)
            _log(
                progress,
                f"[hairstyle] best of {len(scores)} candidates: #{best}, score {scores[best]:.4f}",
            )
        else:
            u0 = init["u"].to(device)

        with torch.no_grad():
            anchor_h = prior.decode_hairstyle(u0).strands[0]

        def h_loss(u, step):
            g = prior.decode_hairstyle(u)
            total, terms = objective(g.strands[0], g.present[0])
            reg = prior.hairstyle_regulariser(u) + cfg.anchor_weight * _drift(
                g.strands[0], anchor_h
            )
            return total + reg, terms

        u = _optimise(
            "hairstyle",
            u0,
            h_loss,
            cfg.hairstyle_steps,
            cfg.lr_hairstyle,
            ckpt,
            state,
            progress,
            on_step,
        )
        if "hairstyle" not in state["done"]:
            finish("hairstyle", t0)

    # (3) per-guide codes, from the hairstyle fit (in its trust region) or the prior's start
    t0 = time.perf_counter()
    if u is not None:
        with torch.no_grad():
            g = prior.decode_hairstyle(u)
        present, latents, anchor_z = g.present[0].clone(), g.latents[0], g.strands[0]
    else:
        present = torch.ones(len(prior.texels), dtype=torch.bool, device=device)
        latents, anchor_z = prior.initial_strands().to(device), None
    if cfg.mode == "full":

        def z_loss(z, step):
            strands = prior.decode_strands(z[None])[0]
            total, terms = objective(strands, present)
            if anchor_z is not None:
                total = total + cfg.anchor_weight * _drift(strands[present], anchor_z[present])
            return total + prior.strand_regulariser(z, present), terms

        latents = _optimise(
            "strands",
            latents,
            z_loss,
            round(cfg.strand_steps * prior.strand_steps_scale),
            cfg.lr_strands if cfg.lr_strands is not None else prior.strand_lr,
            ckpt,
            state,
            progress,
            on_step,
        )
    with torch.no_grad():
        guides = prior.decode_strands(latents[None])[0]
    # baldness: guides mostly outside the masks go bald
    pruned = 0
    if cfg.prune_outside < 1.0:
        with torch.no_grad():
            frac = _outside_fraction(guides, objective)
        drop = present & (frac > cfg.prune_outside)
        if int(drop.sum()) < int(present.sum()):
            pruned = int(drop.sum())
            present = present & ~drop
    with torch.no_grad():
        final_total, final_terms = objective(guides, present)
    if "strands" not in state["done"]:
        finish(
            "strands",
            t0,
            pruned_guides=pruned,
            final_terms=final_terms,
            final_loss=round(float(final_total), 5),
        )
    guides_np = guides[present].cpu().numpy()

    # (4) densify, (5) dense fit. With the dense fit on, stage 4 keeps its groom
    # in checkpoints/densified.safetensors and stage 5 writes groom.data.
    from prior.formats import read_curves

    t0 = time.perf_counter()
    dense_path = out / "groom.data"
    fit_dense = cfg.mode == "full" and cfg.dense_steps > 0
    last = "dense_fit" if fit_dense else "densify"
    dense_out, densified = None, None
    if last in state["done"] and dense_path.is_file():
        dense_out = read_curves(dense_path).points.reshape(-1, 100, 3)
        # stage 5 finished, but a kill may have come before its unlink below
        (ckpt.dir / "densified.safetensors").unlink(missing_ok=True)
    elif fit_dense and "densify" in state["done"]:
        saved = ckpt.load_tensors("densified")
        if saved is not None:
            densified = saved["points"], saved["root_uv"]
    if dense_out is None and densified is None:
        _log(progress, f"[densify] {int(present.sum())} guides ({cfg.upsample})")
        dense, report = prior.densify(
            guides.cpu(), present.cpu(), method=cfg.upsample, frame=cfg.upsample_frame,
            refine=cfg.refine,
            progress=lambda s, sec, n: _log(progress, f"[densify] {s}: {n} strands, {sec:.1f} s"),
        )  # fmt: skip
        if fit_dense:
            from recon.dense_fit import root_uv_of

            uv = dense.root_uv if dense.root_uv is not None else root_uv_of(dense.points, head)
            densified = dense.points.float().cpu(), uv.float().cpu()
            ckpt.save_tensors("densified", {"points": densified[0], "root_uv": densified[1]})
        else:
            dense_out = _to_output(dense.points.numpy(), alignment, cfg.export_frame)
            write_curves(dense_path, _curves(dense_out.astype(np.float32)))
        finish("densify", t0, densify={k: v for k, v in report.items() if k not in ("config",)})
        del dense  # ~180 MB; stage 5 holds its own reference

    t0 = time.perf_counter()
    if densified is not None:
        moved, summary = _dense_fit(
            *densified, objective, cfg, head, ckpt, state, progress, on_step
        )
        del densified
        dense_out = _to_output(moved, alignment, cfg.export_frame)
        del moved
        write_curves(dense_path, _curves(dense_out.astype(np.float32)))
        finish("dense_fit", t0, dense_fit=summary)
        (ckpt.dir / "densified.safetensors").unlink(missing_ok=True)  # 185 MB, done with
    elif "dense_fit" not in state["done"]:
        why = "--dense-steps 0" if cfg.mode == "full" else f"{cfg.mode} mode"
        finish("dense_fit", t0, skipped=why, dense_fit=None)

    # (6) export + report
    t0 = time.perf_counter()
    from prior.formats import alembic
    from prior.model import save_codes

    paths = {"groom_data": dense_path}
    groom = _curves(dense_out.astype(np.float32))
    paths["groom_usd"] = out / "groom.usd"
    write_curves(paths["groom_usd"], groom)
    if alembic.available():
        paths["groom_abc"] = out / "groom.abc"
        write_curves(paths["groom_abc"], groom)
    paths["guides_usd"] = out / "guides.usd"
    write_curves(
        paths["guides_usd"],
        _curves(_to_output(guides_np, alignment, cfg.export_frame).astype(np.float32)),
    )
    paths["codes"] = out / "codes.safetensors"
    codes = prior.codes(u, latents, present)
    save_codes(paths["codes"], codes, prior=prior.name, mode=cfg.mode, frame="template")
    metrics = _metrics(state, cfg, len(dense_out), int(present.sum()), alignment)
    if cfg.report:
        metrics["views"] = _report(
            out, views, orientations, dense_out, alignment, head, cfg, metrics, state
        )
        paths["report"] = out / "report.html"
    finish("export", t0)
    metrics["seconds"] = round(sum(state["seconds"].values()), 3)
    metrics["stages"] = {
        k: {"seconds": v, "loss": (state["history"].get(k) or [None])[-1]}
        for k, v in state["seconds"].items()
    }
    paths["metrics"] = out / "metrics.json"
    tmp = paths["metrics"].with_suffix(".tmp")
    tmp.write_text(json.dumps(metrics, indent=1) + "\n")
    os.replace(tmp, paths["metrics"])
    return FitResult(out, paths, metrics, len(dense_out))


def _dense_fit(points, root_uv, objective, cfg, head, ckpt, state, progress, on_step):
    """Stage 5: fit a :mod:`recon.dense_fit` displacement field to the images.

    Each step scores ``cfg.dense_strands`` dense strands (drawn anew per step,
    seeded by the step so a resumed run draws the same ones) with the stage-3
    image and penetration terms plus the trust region and the field's
    smoothness. Then every strand moves and Appendix C's penetration
    correction runs again (when the refinement config has it on).

    Args:
        points: ``(N, 100, 3)`` the densified groom, template frame, metres.
        root_uv: ``(N, 2)`` its roots' scalp UV.

    Returns:
        ``(M, 100, 3)`` numpy, the moved groom (M <= N: strands that still
        penetrate are removed), and a summary for metrics.json.
    """
    from prior.refine import correct_penetration
    from recon.dense_fit import displace, displacement_drift, field_smoothness, zero_field

    device = objective.scale.device
    n = len(points)
    m = min(cfg.dense_strands, n)
    every = torch.ones(m, dtype=torch.bool, device=device)

    def sample(step: int) -> torch.Tensor:
        g = torch.Generator().manual_seed((cfg.seed * 1_000_003 + step) % 2**64)
        return torch.randperm(n, generator=g)[:m].sort().values

    def dense_loss(field, step):
        idx = sample(step)
        base, uv = points[idx].to(device), root_uv[idx].to(device)
        moved = displace(base, uv, field * 0.01)  # the field is in cm
        total, terms = objective(moved, every, interpolate=False)
        reg = cfg.anchor_weight * displacement_drift(moved, base)
        return total + reg + cfg.dense_smooth_weight * field_smoothness(field), terms

    with torch.no_grad():
        before = float(dense_loss(zero_field(cfg.dense_knots, tuple(cfg.dense_resolution),
                                             device=device), -1)[0])  # fmt: skip
    field = _optimise(
        "dense_fit",
        zero_field(cfg.dense_knots, tuple(cfg.dense_resolution), device=device),
        dense_loss,
        cfg.dense_steps,
        cfg.lr_dense,
        ckpt,
        state,
        progress,
        on_step,
        decay=True,
    )
    with torch.no_grad():
        after = float(dense_loss(field, -1)[0])
        cpu_field = field.cpu() * 0.01
        moved, shift = torch.empty_like(points), torch.empty(points.shape[:2])
        for i in range(0, n, 20000):  # in chunks: the groom is ~180 MB
            moved[i : i + 20000] = displace(
                points[i : i + 20000], root_uv[i : i + 20000], cpu_field
            )
            shift[i : i + 20000] = (moved[i : i + 20000] - points[i : i + 20000]).norm(dim=-1)
    summary = {
        "steps": cfg.dense_steps,
        "strands_per_step": m,
        # on one more random draw (step -1), the same before and after; all terms
        "loss_before": round(before, 5),
        "loss_after": round(after, 5),
        "mean_displacement_mm": round(float(shift.mean()) * 1000, 3),
        "max_displacement_mm": round(float(shift.max()) * 1000, 3),
        "removed_penetrating": 0,
        "bent": 0,
    }
    if cfg.refine.penetration:
        moved, keep, pen = correct_penetration(moved, head)
        moved = moved[keep]
        summary["removed_penetrating"], summary["bent"] = pen["removed"], pen["bent"]
    _log(progress, f"[dense_fit] loss {before:.4f} -> {after:.4f}, "
                   f"mean shift {summary['mean_displacement_mm']:.2f} mm")  # fmt: skip
    return moved.numpy(), summary


@torch.no_grad()
def _outside_fraction(guides: torch.Tensor, objective: Objective) -> torch.Tensor:
    """``(T,)`` fraction of each guide's unoccluded samples (over all views)
    that lie more than 3 px (of 512) outside the hair mask."""
    pts = guides[:, objective.index] * objective.scale
    n, k, _ = pts.shape
    out = torch.zeros(n, device=pts.device)
    seen = torch.zeros(n, device=pts.device)
    for view in objective.views:
        h, w = view.size
        uv, z = project(pts.reshape(-1, 3), view.camera)
        unocc, _ = visibility(uv, z, view.head_depth)
        d = sample_maps(view.outside[None], uv)[:, 0] * (512.0 / max(h, w))
        out += ((d > 3.0) & unocc).reshape(n, k).float().sum(1)
        seen += unocc.reshape(n, k).float().sum(1)
    return torch.where(seen > 0, out / seen.clamp_min(1), torch.zeros_like(out))


def _metrics(state: dict, cfg: FitConfig, strands: int, guides: int, alignment) -> dict:
    return {
        "capture": state["capture"],
        "prior": cfg.prior,
        "mode": cfg.mode,
        "preset": cfg.preset,
        "seed": cfg.seed,
        "strands": strands,
        "guides": guides,
        "pruned_guides": state.get("pruned_guides", 0),
        "export_frame": cfg.export_frame,
        "alignment": {**state.get("alignment", {}), "scale": float(alignment.scale)},
        "hairstyle_candidates": state.get("hairstyle_candidates"),
        "final_terms": state.get("final_terms"),
        "densify": state.get("densify"),
        "dense_fit": state.get("dense_fit"),
        "history": state["history"],
    }


def _report(out, views, orientations, dense, alignment, head, cfg, metrics, state) -> list[dict]:
    """Per-view metrics and ``report.html`` (on at most 20K strands)."""
    import trimesh

    from recon.report import view_metrics, write_report

    rng = np.random.default_rng(cfg.seed)
    sub = (
        dense
        if len(dense) <= 20000
        else dense[np.sort(rng.choice(len(dense), 20000, replace=False))]
    )
    if cfg.export_frame == "head":
        sub_capture = alignment.to_capture(sub)
    else:
        sub_capture = sub
    mesh = trimesh.Trimesh(
        alignment.to_capture(np.asarray(head.mesh.vertices)), head.mesh.faces, process=False
    )
    rows = view_metrics(sub_capture, views, orientations, head_mesh=mesh)
    metrics = dict(metrics, views=rows)
    write_report(
        out, views=views, strands=sub_capture, orientations=orientations, metrics=metrics,
        history=state["history"], head_mesh=mesh,
    )  # fmt: skip
    return rows
