"""``groomfit dataset -o DIR``: generate the synthetic training set."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from tqdm import tqdm


def add_parser(sub) -> None:
    p = sub.add_parser(
        "dataset",
        help="generate the synthetic training set (train/test split by seed)",
        description="Generate guide-level grooms of every recipe category, and of the "
        "`mixed` category, into DIR (format: prior/synth/dataset.py). Interrupted runs "
        "resume: finished category files are kept and skipped.",
    )
    p.add_argument("-o", "--output", type=Path, required=True, help="dataset folder")
    p.add_argument(
        "--per-category", type=int, default=100, help="training grooms per category (default 100)"
    )
    p.add_argument(
        "--test-per-category",
        type=int,
        default=10,
        help="held-out grooms per category (default 10)",
    )
    p.add_argument(
        "--extra-roots", type=int, default=0, help="also store N random-root strands per groom"
    )
    p.add_argument(
        "--mixed",
        type=int,
        default=1500,
        help="training grooms of the `mixed` category (recipes combined across the scalp, "
        "with real-hair variation; default 1500, 0 = none)",
    )
    p.add_argument(
        "--mixed-test", type=int, default=100, help="held-out `mixed` grooms (default 100)"
    )
    p.add_argument("--category", action="append", help="only these categories (repeatable)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="processes")
    p.add_argument("--json", action="store_true", help="print the manifest as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    from apps.output import print_json
    from prior import GroomfitError
    from prior.synth import RECIPES
    from prior.synth.dataset import build_dataset

    if args.per_category < 1 or args.test_per_category < 0 or args.extra_roots < 0:
        raise GroomfitError(
            "--per-category must be >= 1, --test-per-category and --extra-roots >= 0"
        )
    if args.mixed < 0 or args.mixed_test < 0:
        raise GroomfitError("--mixed and --mixed-test must be >= 0")
    cats = [c for c in args.category or list(RECIPES) if c != "mixed"]
    counts = {}
    if args.mixed and (args.category is None or "mixed" in args.category):
        counts["mixed"] = (args.mixed, args.mixed_test)
    if not cats and not counts:
        raise GroomfitError("nothing to generate: --category mixed with --mixed 0")
    total = (args.per_category + args.test_per_category) * len(cats) + sum(
        map(sum, counts.values())
    )
    bar = tqdm(total=total, desc="dataset", unit="groom", file=sys.stderr)
    manifest = build_dataset(
        args.output,
        per_category=args.per_category,
        test_per_category=args.test_per_category,
        extra_roots=args.extra_roots,
        categories=cats,
        workers=max(1, args.workers),
        progress=bar.update,
        counts=counts,
    )
    bar.close()
    if args.json:
        print_json(manifest)
    else:
        print(f"wrote {args.output}: {len(manifest['categories'])} categories, {total} grooms")
    return 0
