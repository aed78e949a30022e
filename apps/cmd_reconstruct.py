"""``groomfit reconstruct``: the full pipeline on a capture folder."""

from __future__ import annotations

import time
from pathlib import Path

from prior import GroomfitError


def add_fit_flags(p) -> None:
    """Flags shared by ``groomfit reconstruct`` and ``groomfit demo``."""
    from apps.cmd_densify import add_refine_flags

    p.add_argument("--preset", default="fast", choices=["fast", "quality"],
                   help="step counts and sampling density (default fast)")  # fmt: skip
    p.add_argument("--device", default="cpu", help="torch device, e.g. cuda (default cpu)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random step (default 0)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in the output folder from its last checkpoint")  # fmt: skip
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh even if the output folder holds a run")  # fmt: skip
    p.add_argument(
        "--prior", default="groomgen", metavar="NAME",
        help="the hair prior to fit: groomgen (default), spatial-vae, freq-pca, none "
        "(prior-free points) or one registered under the groomfit.priors entry point; "
        "`groomfit priors` lists them",
    )  # fmt: skip
    p.add_argument(
        "--mode", default="full", choices=["full", "hairstyle"],
        help="full pipeline (default) or the hairstyle code only (stage 3 skipped)",
    )  # fmt: skip
    p.add_argument("--max-image-size", type=int, default=512, metavar="PX",
                   help="downscale views so the long side fits (default 512)")  # fmt: skip
    p.add_argument("--hairstyle-steps", type=int, metavar="N", help="stage 2 steps (preset)")
    p.add_argument("--strand-steps", type=int, metavar="N", help="stage 3 steps (preset)")
    p.add_argument("--candidates", type=int, metavar="K", help="prior samples tried (preset)")
    p.add_argument("--dense-steps", type=int, metavar="N",
                   help="stage 5, the dense fit: steps of a smooth displacement of the dense "
                   "groom fitted to the photos (preset; 0 = off)")  # fmt: skip
    p.add_argument("--export-frame", default="capture", choices=["capture", "head"],
                   help="write grooms in the capture's frame (default) or the template "
                   "head's (metres)")  # fmt: skip
    p.add_argument("--auto-masks", action="store_true",
                   help="estimate missing hair masks (approximate; supply real ones if you can)")  # fmt: skip
    from recon.fit import FitConfig

    # densification: --method --frame --wisps ... as groomfit densify
    add_refine_flags(p, seed=False, method=FitConfig.upsample)
    p.add_argument("--no-report", action="store_true", help="skip report.html")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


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
    from apps.cmd_densify import config_from_args as refine_config
    from recon.fit import preset_config

    refine = refine_config(args)  # resolves args.method
    overrides = {
        "seed": args.seed, "device": args.device, "mode": args.mode, "prior": args.prior,
        "max_image_size": args.max_image_size, "export_frame": args.export_frame,
        "report": not args.no_report, "auto_masks": args.auto_masks,
        "upsample": args.method, "upsample_frame": args.frame, "refine": refine,
    }  # fmt: skip
    for name in ("hairstyle_steps", "strand_steps", "candidates", "dense_steps"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    return preset_config(args.preset, **overrides)


def summary(result, seconds: float) -> dict:
    m = result.metrics
    views = [v for v in m.get("views", []) if v.get("orientation_error_deg") is not None]
    out = {
        "output": str(result.out_dir),
        "strands": result.strands,
        "guides": m["guides"],
        "seconds": round(seconds, 3),
        "stage_seconds": {k: v["seconds"] for k, v in m["stages"].items()},
        "files": {k: str(v) for k, v in result.paths.items()},
    }
    if views:
        import numpy as np

        out["median_orientation_error_deg"] = round(
            float(np.median([v["orientation_error_deg"] for v in views])), 2
        )
        out["mean_mask_iou"] = round(float(np.mean([v["mask_iou"] for v in m["views"]])), 4)
    return out


def print_summary(s: dict) -> None:
    print(f"reconstructed {s['strands']} strands from {s['guides']} guides in {s['seconds']:.0f} s")
    if "median_orientation_error_deg" in s:
        print(f"  median orientation error {s['median_orientation_error_deg']:.1f} deg, "
              f"mean mask IoU {s['mean_mask_iou']:.3f}")  # fmt: skip
    for name, path in s["files"].items():
        print(f"  {name:10s} {path}")


def run(args) -> int:
    from apps.cli import print_json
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
