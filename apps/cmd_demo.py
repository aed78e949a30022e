"""``groomfit demo``: reconstruct the bundled demo capture and score it."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from prior import GroomfitError
from recon.metrics.truth import SCORE_POINTS  # per direction (README)

DEMO_CAPTURE = Path(__file__).resolve().parents[1] / "examples" / "demo_capture"


def add_parser(sub) -> None:
    from apps.cmd_reconstruct import add_fit_flags

    p = sub.add_parser(
        "demo",
        help="reconstruct the bundled demo capture (examples/demo_capture)",
        description="Run `groomfit reconstruct` on the 16-view demo capture that ships with "
        "the source checkout (a real groom rendered on the template head, see "
        "examples/demo_capture/README.md), then score the result against its ground truth "
        "with the benchmark metrics.",
    )
    p.add_argument("-o", "--output", type=Path, default=Path("demo-out"), metavar="DIR",
                   help="output folder (default ./demo-out)")  # fmt: skip
    p.add_argument("--capture", type=Path, default=DEMO_CAPTURE, help=argparse.SUPPRESS)
    add_fit_flags(p)
    p.set_defaults(run=run)


def _finished_demo(out: Path) -> bool:
    """A folder holding a finished `groomfit demo` (redone without asking);
    an interrupted one needs --resume or --overwrite like any run."""
    try:
        state = json.loads((out / "checkpoints" / "state.json").read_text())
    except (OSError, ValueError):
        return False
    return (out / "demo.json").is_file() and "export" in state.get("done", [])


def run(args) -> int:
    from apps.cmd_reconstruct import config_from_args, print_summary, summary
    from apps.output import print_json
    from recon.fit import reconstruct
    from recon.metrics.truth import truth_scores
    from recon.run_folder import RunFolder

    if not (args.capture / "images").is_dir():
        raise GroomfitError(
            f"{args.capture}: the demo capture is missing; it ships with the source checkout "
            "(git clone, then pip install -e .)"
        )
    if args.resume and args.overwrite:
        raise GroomfitError("--resume and --overwrite exclude each other")
    cfg = config_from_args(args)
    start = time.perf_counter()
    overwrite = args.overwrite or (not args.resume and _finished_demo(args.output))
    result = reconstruct(
        args.capture, args.output, cfg, resume=args.resume, overwrite=overwrite,
        progress=not (args.quiet or args.json),
    )  # fmt: skip
    s = summary(result, time.perf_counter() - start)
    s.update(truth_scores(args.capture, result.paths["groom_data"], cfg.run.export_frame,
                          max_points=SCORE_POINTS))  # fmt: skip
    RunFolder(args.output).claim("demo.json")
    (args.output / "demo.json").write_text(json.dumps(s, indent=1) + "\n")
    if args.json:
        print_json(s)
        return 0
    print_summary(s)
    if "scores" in s:
        sc = s["scores"]
        print(f"  against the ground truth (head frame): F1 {sc['f1_3mm_30deg']:.3f} at (3 mm, 30 deg), "
              f"Chamfer {sc['chamfer_mm']:.2f} mm")  # fmt: skip
    if "report" in result.paths:
        print(f"open {result.paths['report']} in a browser to see the fit in every view")
    return 0
