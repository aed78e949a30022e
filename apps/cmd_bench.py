"""``groomfit bench``: the reconstruction benchmark."""

from __future__ import annotations

import platform
from pathlib import Path

from prior import GroomfitError


def _default_output() -> Path | None:
    """``benchmarks/RESULTS.md`` of the checkout groomfit runs from, if any."""
    bench = Path(__file__).resolve().parents[1] / "benchmarks"
    return bench / "RESULTS.md" if bench.is_dir() else None


def add_parser(sub) -> None:
    p = sub.add_parser(
        "bench",
        help="run the reconstruction benchmark",
        description="Render the benchmark scenes (cached), run every method on each in a fresh "
        "process, score against the ground truth and write a markdown table (per scene and "
        "mean: F1 at 2mm/20deg, 3mm/30deg, 4mm/40deg, Chamfer, seconds, peak RSS).",
    )
    p.add_argument("--methods", nargs="+", help="methods to run (default: all)")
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
    p.add_argument("--list", action="store_true", help="list scenes and methods and exit")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    from apps.cli import print_json
    from prior.head import cache_dir
    from recon.bench import METHODS, SCENES, results_markdown, run_bench
    from recon.render import RenderConfig

    if args.list:
        print("scenes: " + " ".join(s.name for s in SCENES))
        print("methods: " + " ".join(METHODS))
        return 0
    if args.views < 1 or args.size < 16:
        raise GroomfitError("--views must be >= 1 and --size >= 16")
    output = args.output or _default_output()
    scene_dir = args.scene_dir or cache_dir() / "bench-scenes"
    cfg = RenderConfig(views=args.views, size=args.size)
    results = run_bench(
        scene_dir, args.methods, args.scenes, cfg, max_points=args.max_points,
        progress=not args.json, reuse=args.reuse,
    )  # fmt: skip
    header = (
        "# Reconstruction benchmark\n\n"
        f"`groomfit bench` on {platform.machine()}, {_cores()} cores; scenes rendered at "
        f"{args.views} views x {args.size}², scored with `groomfit eval recon` metrics "
        "(point-wise precision/recall F1 at distance/angle thresholds, Chamfer in mm). "
        "seconds and peak RSS are the method's own process."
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


def _cores() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
