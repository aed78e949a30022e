"""``groomfit reconstruct``: the full pipeline on a capture folder."""

from __future__ import annotations

import time
from pathlib import Path

from prior import GroomfitError


def add_fit_flags(p) -> None:
    """Flags shared by ``groomfit reconstruct`` and ``groomfit demo``: one per
    :class:`recon.config.FitConfig` setting (:mod:`apps.config_flags`) plus the
    run-folder and output flags."""
    from apps.config_flags import add_config_flags

    add_config_flags(p)
    p.add_argument("--resume", action="store_true",
                   help="continue the run in the output folder from its last checkpoint")  # fmt: skip
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh even if the output folder holds a run")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "reconstruct",
        help="reconstruct the groom of a capture (the full pipeline)",
        description="Fit the groom of CAPTURE (images/, masks/, cameras: COLMAP sparse/0, "
        "transforms.json or cameras.npz): orientation maps, head alignment, hairstyle code, "
        "per-guide strand codes, densification to ~150K strands, optional dense fit, export. Writes to DIR: "
        "groom.usd (+ groom.abc with the Alembic extra), guides.usd, groom.data, "
        "codes.safetensors, metrics.json, report.html, and checkpoints/ for --resume.",
    )
    p.add_argument("capture", type=Path, metavar="CAPTURE", help="capture folder")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="DIR", help="output folder")
    add_fit_flags(p)
    p.set_defaults(run=run)


def config_from_args(args):
    """The validated config of the flags; the neural upsampler's weights are
    checked here, before any work is done."""
    from apps.config_flags import config_from_args as from_flags

    cfg = from_flags(args)
    if cfg.densify.upsample == "neural":
        from prior.upsampler import shipped_upsampler

        shipped_upsampler()  # missing or broken weights fail here
    return cfg


def summary(result, seconds: float) -> dict:
    from recon.batch import view_summary

    m = result.metrics
    return {
        "output": str(result.out_dir),
        "strands": result.strands,
        "guides": m["guides"],
        "seconds": round(seconds, 3),
        "stage_seconds": {k: v["seconds"] for k, v in m["stages"].items()},
        "files": {k: str(v) for k, v in result.paths.items()},
        **view_summary(m),
    }


def print_summary(s: dict) -> None:
    print(f"reconstructed {s['strands']} strands from {s['guides']} guides in {s['seconds']:.0f} s")
    if "median_orientation_error_deg" in s:
        print(f"  median orientation error {s['median_orientation_error_deg']:.1f} deg, "
              f"mean mask IoU {s['mean_mask_iou']:.3f}")  # fmt: skip
    for name, path in s["files"].items():
        print(f"  {name:10s} {path}")


def run(args) -> int:
    from apps.output import print_json
    from recon.fit import reconstruct

    if not args.capture.is_dir():
        raise GroomfitError(f"{args.capture}: no such capture folder")
    if args.resume and args.overwrite:
        raise GroomfitError("--resume and --overwrite exclude each other")
    cfg = config_from_args(args)
    start = time.perf_counter()
    result = reconstruct(
        args.capture, args.output, cfg, resume=args.resume, overwrite=args.overwrite,
        progress=not (args.quiet or args.json),
    )  # fmt: skip
    s = summary(result, time.perf_counter() - start)
    print_json(s) if args.json else print_summary(s)
    return 0
