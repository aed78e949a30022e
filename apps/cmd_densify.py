"""``groomfit densify``: guide strands -> a dense groom (upsampling + refinement)."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path


def add_refine_flags(p, seed: bool = True, method: str | None = None) -> None:
    """The upsampling and refinement flags, shared with ``groomfit sample --densify``
    and ``groomfit reconstruct`` (``method``: its default, else ``DEFAULT_METHOD``)."""
    from prior.densify import DEFAULT_METHOD, DETAIL_SIGMA, METHODS
    from prior.refine import RefineConfig

    d = RefineConfig()
    p.set_defaults(default_method=method or DEFAULT_METHOD)
    p.add_argument(
        "--method",
        choices=list(METHODS),
        help="upsampling of the guides to the 216x288 scalp map: the neural upsampler "
        "(prior/weights/upsampler.safetensors) or a baseline "
        f"(default {method or DEFAULT_METHOD})",
    )
    p.add_argument(
        "--no-neural",
        action="store_true",
        help="upsample by bilinear interpolation instead of the neural upsampler "
        "(unless --method names a baseline)",
    )
    p.add_argument(
        "--frame",
        default="scalp",
        choices=["scalp", "global"],
        help="interpolate guides transported along the scalp normals (default) or "
        "as plain root-relative displacements",
    )
    p.add_argument(
        "--no-lift",
        action="store_true",
        help="do not lift each transported guide copy to its guide's height above the "
        "scalp (the default lift keeps scalp-hugging styles such as buns out of the head)",
    )
    p.add_argument(
        "--detail-sigma",
        type=float,
        default=DETAIL_SIGMA,
        metavar="M",
        help="keep the guides' curls and waves: blend their shapes smoothed over this arc "
        "length (m) and copy the rest from the strongest neighbour; 0 blends whole strands "
        f"(default {DETAIL_SIGMA})",
    )
    p.add_argument(
        "--wisps",
        type=int,
        default=d.wisps,
        metavar="W",
        help=f"k-means wisp clusters; 0 = none (default {d.wisps})",
    )
    p.add_argument(
        "--stickiness",
        type=float,
        default=d.stickiness,
        metavar="S",
        help=f"wisp stickiness s of Eq. 7; 0 = none (default {d.stickiness})",
    )
    p.add_argument(
        "--noise",
        type=float,
        default=d.noise,
        metavar="X",
        help=f"frequency-domain noise; 0 = regular, 0.2 = messy (default {d.noise})",
    )
    p.add_argument(
        "--duplicates",
        type=int,
        default=d.duplicates,
        metavar="K",
        help=f"copies of every dense strand, varied (default {d.duplicates})",
    )
    p.add_argument(
        "--no-penetration",
        action="store_true",
        help="skip the penetration correction (and removal of strands inside the head)",
    )
    if seed:
        p.add_argument("--seed", type=int, default=0, help="seed of every random step (default 0)")
        p.add_argument(
            "--units",
            default="m",
            choices=["m", "cm", "mm"],
            help="units of the written file (default m)",
        )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")  # fmt: skip


def add_parser(sub) -> None:
    p = sub.add_parser(
        "densify",
        help="densify guide strands into a full groom",
        description="Upsample guide strands on the template head to the 216x288 scalp map "
        "(~25K strands), then refine: frequency noise, wisps, x6 duplication (~150K strands) "
        "and penetration correction. Guide roots must lie on the template head's scalp "
        "(e.g. `groomfit synth --roots guide`, `groomfit sample`); each goes to its nearest "
        "guide texel, texels without a guide are bald.",
    )
    p.add_argument("guides", type=Path,
                   help="groom file with the guide strands, or the codes.safetensors of "
                   "`groomfit reconstruct` (its per-guide codes are decoded)")  # fmt: skip
    p.add_argument("-o", "--output", type=Path, required=True,
                   help="groom file to write (.usd .usdc .abc .ply .hair .data)")  # fmt: skip
    add_refine_flags(p)
    p.set_defaults(run=run)


def check_output(path: Path) -> None:
    """Refuse an output extension no writer knows before any work is done."""
    from prior import GroomfitError
    from prior.formats import WRITE_EXTENSIONS

    if path.suffix.lower() not in WRITE_EXTENSIONS:
        raise GroomfitError(
            f"{path}: cannot write '{path.suffix or 'no extension'}' files; "
            f"use one of {', '.join(WRITE_EXTENSIONS)}"
        )


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def upsample_method(args) -> str:
    """``--method`` / ``--no-neural`` -> the upsampling method (checked)."""
    from prior import GroomfitError

    if args.no_neural and args.method == "neural":
        raise GroomfitError("--no-neural and --method neural contradict each other")
    if args.method:
        return args.method
    return "bilinear" if args.no_neural else args.default_method


def config_from_args(args):
    """The validated :class:`prior.refine.RefineConfig` of the flags (raises
    :class:`GroomfitError` on a bad value, before any work is done); also
    resolves ``args.method`` and checks the upsampler weights it needs."""
    from prior import GroomfitError
    from prior.refine import RefineConfig

    args.method = upsample_method(args)
    if not (math.isfinite(args.detail_sigma) and args.detail_sigma >= 0):
        raise GroomfitError(f"--detail-sigma must be >= 0, not {args.detail_sigma}")
    if args.method == "neural":
        from prior.upsampler import shipped_upsampler

        shipped_upsampler()  # missing or broken weights fail here, before any work

    return RefineConfig(
        noise=args.noise, wisps=args.wisps, stickiness=args.stickiness,
        duplicates=args.duplicates, penetration=not args.no_penetration, seed=args.seed,
    ).validate()  # fmt: skip


def densify(gmap, args, cfg, head=None) -> tuple:
    """Upsample a :class:`prior.guide_grid.GuideMap` and refine it with ``cfg``.

    Returns the dense :class:`Strands` and the summary dict (``strands``,
    ``guides``, ``dense_strands``, ``seconds`` per stage, penetration per mille).
    """
    from prior.densify import upsample
    from prior.refine import refine

    t = time.perf_counter()
    dense = upsample(gmap.strands, gmap.present, method=args.method, frame=args.frame,
                     keep_clearance=not args.no_lift, head=head,
                     detail_sigma=args.detail_sigma)  # fmt: skip
    up_s = time.perf_counter() - t
    _log(f"upsample ({args.method}): {int(gmap.present.sum())} guides -> {len(dense)} strands "
         f"in {up_s:.1f} s")  # fmt: skip

    def progress(stage: str, seconds: float, n: int) -> None:
        _log(f"{stage}: {n} strands in {seconds:.1f} s")

    groom, report = refine(dense, cfg, head=head, progress=progress)
    summary = {
        "guides": int(gmap.present.sum()),
        "dense_strands": len(dense),
        "strands": len(groom),
        "method": args.method,
        "frame": args.frame,
        "lift": not args.no_lift,
        "detail_sigma": args.detail_sigma,
        "seconds": {"upsample": up_s, **report["seconds"]},
        "penetration_permille_before": report["penetration_permille_before"],
        "penetration_permille_after": report["penetration_permille_after"],
        "penetration_strand_permille_before": report["penetration_strand_permille_before"],
        "penetration_strand_permille_after": report["penetration_strand_permille_after"],
        "removed_penetrating": report["removed_penetrating"],
        "config": report["config"],
    }
    return groom, summary


def write_and_report(groom, summary: dict, args, t0: float) -> None:
    """Write the dense groom and print the summary (JSON with ``--json``)."""
    from apps.output import print_json
    from prior.formats import write_curves

    t = time.perf_counter()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    write_curves(args.output, groom.to_curves(guide=False), units=args.units)
    summary["seconds"]["write"] = time.perf_counter() - t
    summary["seconds"]["total"] = time.perf_counter() - t0
    summary["output"] = str(args.output)
    _log(f"write: {len(groom)} strands in {summary['seconds']['write']:.1f} s")
    if args.json:
        print_json(summary)
    else:
        print(f"{summary['strands']} strands from {summary['guides']} guides "
              f"({summary['method']}) in {summary['seconds']['total']:.1f} s; penetration "
              f"{summary['penetration_permille_before']:.2f} -> "
              f"{summary['penetration_permille_after']:.2f} per mille of vertices, "
              f"{summary['removed_penetrating']} strands removed")  # fmt: skip
        print(f"wrote {args.output}")


def run(args) -> int:
    import torch

    from prior.formats import read_curves
    from prior.guide_grid import guide_map
    from prior.strands import Strands

    t0 = time.perf_counter()
    check_output(args.output)
    cfg = config_from_args(args)
    if args.guides.suffix == ".safetensors":
        from prior.model import read_codes
        from prior.registry import load_prior

        codes, meta = read_codes(args.guides)
        prior = load_prior(meta["prior"])  # the prior that fitted them
        with torch.no_grad():
            decoded = prior.decode_codes(codes)
        guides = decoded.groom(0)
    else:
        guides = Strands.from_curves(read_curves(args.guides))
    with torch.no_grad():
        gmap = guide_map(guides, what=str(args.guides))
        _log(f"read: {len(guides)} strands -> {int(gmap.present.sum())} guide texels")
        groom, summary = densify(gmap, args, cfg)
    summary["input_strands"] = len(guides)
    write_and_report(groom, summary, args, t0)
    return 0
