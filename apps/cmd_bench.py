"""``groomfit bench``: the reconstruction benchmark."""

from __future__ import annotations

import platform
from pathlib import Path

from prior import GroomfitError


def _default_output(name: str = "RESULTS.md") -> Path | None:
    """``benchmarks/NAME`` of the checkout groomfit runs from, if any."""
    bench = Path(__file__).resolve().parents[1] / "benchmarks"
    return bench / name if bench.is_dir() else None


def add_parser(sub) -> None:
    from apps.cmd_batch import add_executor_flags

    p = sub.add_parser(
        "bench",
        help="run the reconstruction benchmark",
        description="Render the benchmark scenes (cached), run every method on each in a fresh "
        "process, score against the ground truth and write a markdown table (per scene and "
        "mean: F1 at 2mm/20deg, 3mm/30deg, 4mm/40deg, Chamfer, seconds, peak RSS).",
    )
    p.add_argument("--methods", nargs="+",
                   help="methods to run (default: mean retrieval points hairstyle full; "
                   "also full-no-dense (without stage 5), geometry (the line field alone, scored as a point set in a "
                   "table of its own) and prior:NAME)")  # fmt: skip
    p.add_argument(
        "--priors", nargs="+", metavar="NAME",
        help="compare priors instead: 'all' or names (see `groomfit priors`); the full "
        "pipeline with each on the same scenes, a table in benchmarks/PRIORS.md (F1, Chamfer, "
        "messiness vs the truth, seconds, and each prior's held-out encode/decode errors) and "
        "one figure per scene (the same view reconstructed with each prior)",
    )  # fmt: skip
    p.add_argument("--scenes", nargs="+", help="scenes to run (default: all)")
    p.add_argument(
        "--scene-dir", type=Path,
        help="where rendered scenes are cached (default: the groomfit cache folder)",
    )  # fmt: skip
    p.add_argument("--views", type=int, default=16, help="views per scene (default 16)")
    p.add_argument("--size", type=int, default=512, help="image size (default 512)")
    p.add_argument(
        "--max-points", type=int,
        help="score at most this many points per direction (unbiased estimate; default exact)",
    )  # fmt: skip
    p.add_argument(
        "-o", "--output", type=Path,
        help="markdown table to write (default benchmarks/RESULTS.md of the checkout)",
    )  # fmt: skip
    p.add_argument("--reuse", action="store_true",
                   help="score finished runs found in the run folders instead of rerunning them "
                   "(continue an interrupted bench)")  # fmt: skip
    add_executor_flags(p, default_workers="1: one run at a time, so that seconds compare")
    p.add_argument("--list", action="store_true", help="list scenes and methods and exit")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(run=run)


def executor_options(args) -> dict:
    """``run_bench``'s engine arguments of the flags: local processes one at a
    time unless asked otherwise."""
    from apps.cmd_batch import checked_engine

    return {"engine": checked_engine(args, "local"), "workers": args.workers or 1,
            "address": args.ray_address, "cpus_per_task": args.cpus_per_task,
            "gpus_per_task": args.gpus_per_task or 0.0}  # fmt: skip


def _spread(options: dict) -> str:
    """The header's words for how the runs shared the machine."""
    if options["engine"] == "ray":
        return " Runs were spread over Ray, so their seconds are not comparable."
    if options["workers"] > 1:
        return f" {options['workers']} runs at a time shared the cores."
    return ""


def run(args) -> int:
    from apps.output import print_json
    from prior.head import cache_dir
    from recon.bench import SCENES, method_names, results_markdown, run_bench
    from recon.executor import available_cores
    from recon.render import RenderConfig

    if args.list:
        print("scenes: " + " ".join(s.name for s in SCENES))
        print("methods: " + " ".join(method_names()))
        return 0
    if args.views < 1 or args.size < 16:
        raise GroomfitError("--views must be >= 1 and --size >= 16")
    if args.priors:
        if args.methods:
            raise GroomfitError("--methods and --priors exclude each other")
        return _run_priors(args)
    options = executor_options(args)
    output = args.output or _default_output()
    scene_dir = args.scene_dir or cache_dir() / "bench-scenes"
    cfg = RenderConfig(views=args.views, size=args.size)
    results = run_bench(
        scene_dir, args.methods, args.scenes, cfg, max_points=args.max_points,
        progress=not args.json, reuse=args.reuse, **options,
    )  # fmt: skip
    header = (
        "# Reconstruction benchmark\n\n"
        f"`groomfit bench` on {platform.machine()}, {available_cores()} cores; scenes rendered at "
        f"{args.views} views x {args.size}², scored with `groomfit eval recon` metrics "
        "(point-wise precision/recall F1 at distance/angle thresholds, Chamfer in mm). "
        "seconds and peak RSS are the method's own process." + _spread(options)
    )
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(results_markdown(results, header))
    if args.json:
        print_json(results)
    else:
        print(results_markdown(results))
        if output is not None:
            print(f"wrote {output}")
    return 0


def _run_priors(args) -> int:
    from apps.output import print_json
    from prior.evaluate import hairstyle_metrics, heldout_split
    from prior.head import cache_dir
    from prior.registry import load_prior, prior_names
    from recon.bench import (
        prior_figure,
        prior_method,
        prior_predictions,
        priors_markdown,
        run_bench,
    )
    from recon.executor import available_cores
    from recon.render import RenderConfig

    options = executor_options(args)
    known = prior_names()
    if "all" in args.priors and len(args.priors) > 1:
        raise GroomfitError("--priors takes 'all' or a list of names, not both")
    names = known if args.priors == ["all"] else args.priors
    unknown = [n for n in names if n not in known]
    if unknown:
        raise GroomfitError(f"unknown prior(s) {', '.join(unknown)}; known: {', '.join(known)}")
    priors = {
        n: load_prior(n) for n in names
    }  # a prior that cannot load fails now, not hours later
    output = args.output or _default_output("PRIORS.md")
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
    scene_dir = args.scene_dir or cache_dir() / "bench-scenes"
    results = run_bench(
        scene_dir, [prior_method(n) for n in names], args.scenes,
        RenderConfig(views=args.views, size=args.size), max_points=args.max_points,
        progress=not args.json, reuse=args.reuse, **options,
    )  # fmt: skip
    split = heldout_split()
    heldout = {}
    for n, prior in priors.items():
        if prior.hairstyle_size:
            heldout[n] = hairstyle_metrics(prior, split)
    results["heldout"] = heldout
    figures = {}
    if output is not None:
        for scene in results["scenes"]:
            preds = prior_predictions(scene_dir, scene, names)
            path = output.parent / "priors" / f"{scene}.jpg"
            prior_figure(scene_dir / scene, preds, path)
            figures[scene] = path.relative_to(output.parent).as_posix()
    header = (
        "# Comparing priors\n\n"
        f"`groomfit bench --priors {' '.join(args.priors)}` on {platform.machine()}, {available_cores()} "
        f"cores; the full reconstruction (fast preset) with each prior on the benchmark scenes "
        f"({args.views} views x {args.size}², see RESULTS.md), scored against the truth. "
        "'messiness vs GT' is paper Eq. 8 of the dense groom minus the truth's (20K strands each; "
        "below zero = smoother than the truth)." + _spread(options)
    )
    if output is not None:
        output.write_text(priors_markdown(results, names, header, heldout, figures))
    if args.json:
        print_json(results)
    else:
        print(priors_markdown(results, names, heldout=heldout))
        if output is not None:
            print(f"wrote {output}")
    return 0
