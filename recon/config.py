"""Settings of a reconstruction: small nested dataclasses that validate themselves.

:class:`FitConfig` groups them by what they steer::

    FitConfig
      run        RunConfig        what to fit, on which device, what to write
      objective  ObjectiveConfig  loss weights and how densely the losses sample
      steps      StepsConfig      the stage-2/3 searches, step counts and learning rates
      densify    DensifyConfig    stage 4: upsampling method and refinement (prior.refine)
      dense      DenseFitConfig   stage 5, the optional dense fit (recon.dense_fit), and 5b,
                                  strands grown through the line field

Every leaf field name is unique across the tree, so a leaf can be set by its
name alone (:meth:`FitConfig.with_values`, :func:`preset_config`) and the
command line derives one flag per leaf from it (``apps/config_flags.py``):
the field's ``metadata`` carries its help text and, where the flag is not the
field name, its ``flag``. A preset (:data:`PRESETS`) is a set of leaf values.
"""

from __future__ import annotations

import json
import math
from dataclasses import Field, asdict, dataclass, field, fields, replace
from typing import NamedTuple

import torch

from prior import GroomfitError
from prior.densify import DETAIL_SIGMA, FRAMES, METHODS
from prior.refine import RefineConfig
from recon.orientation.config import OrientationConfig

VIEW_WEIGHTS = ("agreement", "loss")  # ObjectiveConfig.view_weights

__all__ = [
    "PRESETS",
    "DenseFitConfig",
    "DensifyConfig",
    "FitConfig",
    "Leaf",
    "ObjectiveConfig",
    "RunConfig",
    "StepsConfig",
    "leaf_fields",
    "preset_config",
]


def _help(text: str, **extra) -> dict:
    return {"help": text, **extra}


def _check_device(name: str) -> None:
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise GroomfitError(f"unknown device {name!r} (cpu, cuda, cuda:0, ...)") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise GroomfitError(f"device {name!r} asked for, but torch sees no CUDA device")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise GroomfitError(
                f"device {name!r}: torch sees {torch.cuda.device_count()} CUDA device(s)"
            )
    elif device.type != "cpu":
        raise GroomfitError(f"device {name!r}: only cpu and cuda are supported")


def _nonnegative(cfg, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not (math.isfinite(value) and value >= 0):
            raise GroomfitError(f"{name.replace('_', '-')} must be >= 0, not {value}")


@dataclass
class RunConfig:
    """What is fitted, where it runs and what is written."""

    prior: str = field(default="groomgen", metadata=_help(
        "the hair prior: groomgen, spatial-vae, freq-pca, none (prior-free points) or one "
        "registered under the groomfit.priors entry point (`groomfit priors` lists them)",
        metavar="NAME"))  # fmt: skip
    mode: str = field(default="full", metadata=_help(
        "full pipeline, or the hairstyle code only (stage 3 skipped)",
        choices=("full", "hairstyle")))  # fmt: skip
    seed: int = field(default=0, metadata=_help("seed of every random step"))
    device: str = field(default="cpu", metadata=_help("torch device, e.g. cuda"))
    max_image_size: int = field(default=512, metadata=_help(
        "downscale views so the long side fits", metavar="PX"))  # fmt: skip
    auto_masks: bool = field(default=False, metadata=_help(
        "estimate missing hair masks (approximate, GrabCut; supply real ones if you can)"))  # fmt: skip
    export_frame: str = field(default="capture", metadata=_help(
        "write grooms in the capture's frame or the template head's (metres)",
        choices=("capture", "head")))  # fmt: skip
    report: bool = field(default=True, metadata=_help("report.html"))
    checkpoint_every: int = field(default=25, metadata=_help(
        "optimisation steps between checkpoints", metavar="N"))  # fmt: skip

    def validate(self) -> RunConfig:
        if self.mode == "points":
            raise GroomfitError("mode 'points' is now the prior 'none' (--prior none)")
        if self.mode not in ("full", "hairstyle"):
            raise GroomfitError(f"mode must be full or hairstyle, not {self.mode!r}")
        from prior.registry import prior_names

        if self.prior not in prior_names():
            raise GroomfitError(f"unknown prior {self.prior!r}; known: {', '.join(prior_names())}")
        if self.export_frame not in ("capture", "head"):
            raise GroomfitError("export frame must be 'capture' or 'head'")
        if self.max_image_size < 32:
            raise GroomfitError("max image size must be at least 32 pixels")
        if self.checkpoint_every < 1:
            raise GroomfitError("checkpoint-every must be >= 1")
        if self.seed < 0:
            raise GroomfitError(f"seed must be >= 0, not {self.seed}")
        _check_device(self.device)
        return self


@dataclass
class ObjectiveConfig:
    """Weights of the loss terms and how densely the losses sample.

    The terms are :class:`recon.objective.Objective`'s. Units: orientation ``sin²`` (0..1), outside and coverage distances in
    pixels of a 512-pixel image (Huber), penetration in mm², drift in cm².
    The prior's own terms (‖h‖², ‖z‖², smoothness) carry the prior's weights.
    """

    orientation_weight: float = field(default=1.0, metadata=_help("orientation term"))
    outside_weight: float = field(default=0.2, metadata=_help("hair outside the masks, per px"))
    coverage_weight: float = field(default=0.005, metadata=_help("mask left uncovered, per px"))
    penetration_weight: float = field(default=0.01, metadata=_help("head penetration, per mm²"))
    anchor_weight: float = field(default=0.05, metadata=_help(
        "drift from each stage's start, per cm² (a trust region)"))  # fmt: skip
    # with the fitting weight a short groom, inside every hair mask, would beat
    # the long groom that fills them
    candidate_coverage_weight: float = field(default=0.2, metadata=_help(
        "coverage weight that ranks the hairstyle candidates"))  # fmt: skip
    point_stride: int = field(default=3, metadata=_help(
        "every n-th of a strand's 100 points enters the losses", metavar="N"))  # fmt: skip
    interpolate: int = field(default=2, metadata=_help(
        "image terms also see the guides bilinearly upsampled x this (0: guides only)",
        metavar="N"))  # fmt: skip
    # a measured orientation is the dominant one of the hair around a pixel and the
    # fitted strands are a sample of the hair; comparing like with like scores the
    # truth better, but did not fit better (benchmarks/ORIENTATION_LOSS.md)
    orientation_sigma: float = field(default=0.0, metadata=_help(
        "compare each mask pixel's measured orientation with the dominant orientation of "
        "the strands within this Gaussian sigma (pixels of the working image, widened to "
        "the strands' spacing; the orientation filter's footprint is "
        f"{OrientationConfig().footprint:.2f}) instead of the nearest segment's (0)",
        metavar="PX"))  # fmt: skip
    coverage_pixels: int = field(default=800, metadata=_help(
        "mask pixels sampled per view", metavar="N"))  # fmt: skip
    # a view where the groom is still wrong is not an outlier: weighting by the loss
    # let the fit give up the views that show where it is wrong (benchmarks/VIEW_WEIGHTS.md)
    view_weights: str = field(default="agreement", metadata=_help(
        "how the views' image losses are weighted: 'loss', down for a view whose loss is far "
        "above the median; 'agreement', the same but only as far as the view's mask "
        "disagrees with the hull carved from all masks (needs stage 1b; without it, as "
        "'loss')", choices=VIEW_WEIGHTS))  # fmt: skip
    # off by default until it helps every bench scene (benchmarks/GEOMETRY_FIT.md)
    geometry: bool = field(default=False, metadata=_help(
        "stage 1b: the multi-view hair geometry (volume, 3D line field, out/geometry/) "
        "and its 3D terms in every later stage"))  # fmt: skip
    line_weight: float = field(default=1.0, metadata=_help(
        "seen strand points off the 3D line field (Cauchy kernel, 2 mm)"))  # fmt: skip
    volume_weight: float = field(default=0.01, metadata=_help(
        "strand points outside the hair volume, per mm²"))  # fmt: skip

    def validate(self) -> ObjectiveConfig:
        _nonnegative(self, "orientation_weight", "outside_weight", "coverage_weight",
                     "penetration_weight", "anchor_weight", "candidate_coverage_weight",
                     "line_weight", "volume_weight", "orientation_sigma")  # fmt: skip
        if not 1 <= self.point_stride <= 33:
            raise GroomfitError("point stride must be 1..33")
        if self.interpolate < 0 or self.coverage_pixels < 1:
            raise GroomfitError("interpolate must be >= 0 and coverage-pixels >= 1")
        if self.view_weights not in VIEW_WEIGHTS:
            raise GroomfitError(
                f"view weights must be one of {', '.join(VIEW_WEIGHTS)}, not {self.view_weights!r}"
            )
        return self


@dataclass
class StepsConfig:
    """Stages 2 and 3: the hairstyle search, step counts, learning rates, pruning.

    Stage 3 runs ``round(strand_steps * prior.strand_steps_scale)`` steps: the
    ``none`` prior's 3.125 gives 250 (fast) and 781 (quality).
    """

    candidates: int = field(default=64, metadata=_help(
        "prior samples tried as the initial hairstyle code", metavar="K"))  # fmt: skip
    bank: bool = field(default=True, metadata=_help(
        "the encoded procedural-groom bank among the hairstyle candidates"))  # fmt: skip
    # off by default: it wins the image-loss ranking on bob too, where it costs
    # 0.18 F1 (benchmarks/RESULTS.md, first section)
    grown: bool = field(default=False, metadata=_help(
        "one more hairstyle candidate: guides grown through the 3D line field (stage 1b) from "
        "every guide root, encoded by the prior (needs stage 1b)"))  # fmt: skip
    # coarse to fine: scoring every candidate on every view was half of stage 2
    screen_views: int = field(default=4, metadata=_help(
        "views (spread over the capture) every hairstyle candidate is scored on first; "
        "0 = score every candidate on every view", metavar="V"))  # fmt: skip
    screen_keep: int = field(default=16, metadata=_help(
        "the best candidates of that first pass, scored again on every view", metavar="K"))  # fmt: skip
    hairstyle_steps: int = field(default=60, metadata=_help("stage 2 steps", metavar="N"))
    strand_steps: int = field(default=80, metadata=_help(
        "stage 3 steps (x the prior's strand step scale)", metavar="N"))  # fmt: skip
    lr_hairstyle: float = field(default=0.05, metadata=_help(
        "Adam step of the hairstyle code (standard units)"))  # fmt: skip
    lr_strands: float | None = field(default=None, metadata=_help(
        "Adam step of the per-guide codes (default: the prior's)"))  # fmt: skip
    prune_outside: float = field(default=0.6, metadata=_help(
        "guides with this fraction of points outside the masks go bald (1: never)"))  # fmt: skip

    def validate(self) -> StepsConfig:
        for name in ("hairstyle_steps", "strand_steps", "candidates", "screen_views"):
            if getattr(self, name) < 0:
                raise GroomfitError(f"{name.replace('_', '-')} must be >= 0")
        if self.screen_keep < 1:
            raise GroomfitError("screen-keep must be >= 1")
        _nonnegative(self, "lr_hairstyle", "prune_outside")
        if self.lr_strands is not None:
            _nonnegative(self, "lr_strands")
        return self


@dataclass
class DensifyConfig:
    """Stage 4: the guides upsampled to the dense scalp map, then refined.

    As :func:`prior.protocol.densify_guides` does it (``groomfit densify``)."""

    # bilinear: the committed benchmark tables (benchmarks/RESULTS.md, PRIORS.md) use it
    upsample: str = field(default="bilinear", metadata=_help(
        "upsampling of the guides to the 216x288 scalp map", flag="method",
        choices=tuple(METHODS)))  # fmt: skip
    upsample_frame: str = field(default="scalp", metadata=_help(
        "interpolate guides transported along the scalp normals, or as plain "
        "root-relative displacements", flag="frame", choices=tuple(FRAMES)))  # fmt: skip
    # a blend of guides whose curls differ in phase is a smooth strand (prior.densify)
    detail_sigma: float = field(default=DETAIL_SIGMA, metadata=_help(
        "keep the curls and waves of the guides: blend their shapes smoothed over this arc "
        "length (m) and copy the rest from the strongest neighbour (0: blend whole strands)",
        metavar="M"))  # fmt: skip
    refine: RefineConfig = field(default_factory=RefineConfig)

    def validate(self) -> DensifyConfig:
        if self.upsample not in METHODS or self.upsample_frame not in FRAMES:
            raise GroomfitError(f"upsample must be one of {', '.join(METHODS)} and its frame "
                                f"one of {', '.join(FRAMES)}")  # fmt: skip
        _nonnegative(self, "detail_sigma")
        self.refine.validate()
        return self


@dataclass
class DenseFitConfig:
    """Stage 5 (full mode only): a smooth displacement field over the scalp and
    along the strands, fitted to the images.

    See :mod:`recon.dense_fit`."""

    dense_steps: int = field(default=60, metadata=_help(
        "stage 5, the dense fit: steps of a smooth displacement of the dense groom fitted "
        "to the photos (0: off)", metavar="N"))  # fmt: skip
    dense_strands: int = field(default=3000, metadata=_help(
        "dense strands sampled per step", metavar="N"))  # fmt: skip
    dense_resolution: tuple[int, int] = field(default=(48, 64), metadata=_help(
        "the displacement field's scalp grid", metavar=("ROWS", "COLS")))  # fmt: skip
    dense_knots: int = field(default=6, metadata=_help(
        "the field's knots along the strand", metavar="N"))  # fmt: skip
    lr_dense: float = field(default=0.35, metadata=_help(
        "Adam step of the field (cm), cosine decay to 0 over the steps"))  # fmt: skip
    dense_smooth_weight: float = field(default=0.03, metadata=_help(
        "the field's smoothness, per cm²"))  # fmt: skip
    grow: bool = field(default=True, metadata=_help(
        "stage 5b: a strand the 3D line field contradicts is replaced by one grown from its "
        "root through the line field, when the line field confirms that one (runs stage 1b, "
        "the geometry; its 3D terms only with --geometry)"))  # fmt: skip
    # the smooth field cannot move a strand that densification put between the hairs
    # the photos show (sparse hair): each one the masks carve moves on its own first
    snap_steps: int = field(default=30, metadata=_help(
        "stage 5c: Adam steps of each dense strand that lies partly outside the hair masks "
        "fitted into them on its own, before the carving (0: off)", metavar="N"))  # fmt: skip
    lr_snap: float = field(default=0.1, metadata=_help(
        "Adam step of those strands' offsets (cm), cosine decay to 0 over the steps"))  # fmt: skip
    # a strand the masks carve away is hair no photo shows (benchmarks/RESULTS.md)
    carve: float = field(default=0.5, metadata=_help(
        "stage 5c: drop the dense strands more than this fraction of whose points lie "
        "outside the hair masks of more than one view that sees them (1: keep all)",
        metavar="F"))  # fmt: skip

    def validate(self) -> DenseFitConfig:
        res = tuple(self.dense_resolution)
        if self.dense_strands < 1 or self.dense_knots < 1 or len(res) != 2 or min(res) < 2:
            raise GroomfitError("dense fit: strands and knots must be >= 1, the grid >= 2 x 2")
        if self.dense_steps < 0 or self.snap_steps < 0:
            raise GroomfitError("dense-steps and snap-steps must be >= 0")
        _nonnegative(self, "lr_dense", "dense_smooth_weight", "lr_snap")
        if not 0.0 <= self.carve <= 1.0:
            raise GroomfitError(f"carve must be a fraction in 0..1, got {self.carve!r}")
        return self


PRESETS: dict[str, dict] = {
    "fast": {},
    "quality": {
        "candidates": 256,
        "hairstyle_steps": 150,
        "strand_steps": 250,
        "point_stride": 2,
        "coverage_pixels": 2000,
    },
}
"""Leaf values of each preset over the dataclass defaults (``fast`` is the defaults)."""


@dataclass
class FitConfig:
    """Settings of a reconstruction (``preset`` names the step counts it started from)."""

    preset: str = "fast"
    run: RunConfig = field(default_factory=RunConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    steps: StepsConfig = field(default_factory=StepsConfig)
    densify: DensifyConfig = field(default_factory=DensifyConfig)
    dense: DenseFitConfig = field(default_factory=DenseFitConfig)

    def __post_init__(self) -> None:
        # one seed for every random step: the refinement's follows the run's
        if self.densify.refine.seed != self.run.seed:
            refine = replace(self.densify.refine, seed=self.run.seed)
            self.densify = replace(self.densify, refine=refine)

    def validate(self) -> FitConfig:
        if self.preset not in PRESETS:
            raise GroomfitError(f"preset must be one of {', '.join(PRESETS)}, not {self.preset!r}")
        for part in (self.run, self.objective, self.steps, self.densify, self.dense):
            part.validate()
        return self

    def with_values(self, **values) -> FitConfig:
        """A copy with leaf fields set by name (``candidates=3``, ``wisps=0``, or a
        whole part: ``refine=RefineConfig(...)``); unknown names raise."""
        return _set_leaves(self, dict(values))

    def to_dict(self) -> dict:
        """The config as JSON gives it back (tuples as lists)."""
        return json.loads(json.dumps(asdict(self)))


class Leaf(NamedTuple):
    """One setting: its attribute ``path`` from the root (e.g. ``("steps",
    "candidates")``), its dataclass ``field`` and the config class ``owner`` it is in."""

    path: tuple[str, ...]
    field: Field
    owner: type


def leaf_fields(cls=None, path: tuple[str, ...] = ()) -> list[Leaf]:
    """Every leaf under ``cls`` (default :class:`FitConfig`), depth first."""
    cls = cls or FitConfig
    out = []
    for f in fields(cls):
        if f.type in _NESTED:
            out += leaf_fields(_NESTED[f.type], (*path, f.name))
        else:
            out.append(Leaf((*path, f.name), f, cls))
    return out


_NESTED = {c.__name__: c for c in (RunConfig, ObjectiveConfig, StepsConfig, DensifyConfig,
                                   DenseFitConfig, RefineConfig)}  # fmt: skip
"""The config parts by name (the annotations are strings: ``from __future__``)."""

# settings are named by their leaf (with_values, the command line): no two alike.
# Leaves without help text are no settings (the refinement's seed is the run's).
_names = [x.path[-1] for x in leaf_fields() if "help" in x.field.metadata]
assert len(_names) == len(set(_names)), "config leaf names must be unique"


def _set_leaves(cfg, values: dict):
    """``cfg`` with the leaves named in ``values`` replaced (a name is looked up at
    every level: ``refine`` replaces the whole RefineConfig, ``wisps`` one field)."""
    changes = {}
    for f in fields(cfg):
        if f.name in values:
            changes[f.name] = values.pop(f.name)
        elif f.type in _NESTED:
            sub = getattr(cfg, f.name)
            names = {g.name for g in fields(sub)} | {x.path[-1] for x in leaf_fields(type(sub))}
            mine = {k: values.pop(k) for k in list(values) if k in names}
            if mine:
                changes[f.name] = _set_leaves(sub, mine)
    if values and cfg.__class__ is FitConfig:
        raise GroomfitError(f"unknown setting(s): {', '.join(sorted(values))}")
    return replace(cfg, **changes)


def preset_config(preset: str = "fast", **values) -> FitConfig:
    """The validated :class:`FitConfig` of ``preset`` with leaf ``values`` applied."""
    if preset not in PRESETS:
        raise GroomfitError(f"preset must be one of {', '.join(PRESETS)}, not {preset!r}")
    return FitConfig(preset=preset).with_values(**{**PRESETS[preset], **values}).validate()
