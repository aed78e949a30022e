"""``groomfit synth``: list, generate, preview and describe synthetic grooms."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
from tqdm import tqdm

from prior import GroomfitError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "synth",
        help="procedural synthetic grooms (the prior's training data)",
        description="Generate a groom from a procedural recipe. The same --category, --seed and "
        "--param values always give the same file. Roots: 'guide' (24x32 scalp texels), "
        "'dense' (216x288 texels) or a number of random roots.",
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument(
        "--list", action="store_true", help="list the categories (name first) and exit"
    )
    what.add_argument("--category", help="category to generate (see --list)")
    what.add_argument(
        "--contact-sheet", type=Path, metavar="PNG", help="render every category front/side/back"
    )
    what.add_argument(
        "--stats", action="store_true", help="per-category statistics table (markdown)"
    )
    p.add_argument("--seed", type=int, default=0, help="variation seed (default 0)")
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        help="groom file to write (.usd .usda .usdc .abc .ply .hair .data)",
    )
    p.add_argument("--roots", default="guide", help="guide | dense | N (default guide)")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a recipe parameter",
    )
    p.add_argument(
        "--units", default="m", choices=["m", "cm", "mm"], help="units of the written file"
    )
    p.add_argument("--seeds", type=int, default=4, help="with --stats: seeds per category")
    p.add_argument("--of", action="append", metavar="CATEGORY",
                   help="with --stats or --contact-sheet: only these categories (repeatable)")  # fmt: skip
    p.add_argument(
        "--compare", type=Path, action="append", default=[], metavar="GROOM",
        help="with --stats: add the statistics of this groom file (repeatable)",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print numbers as JSON")
    p.set_defaults(run=run)


def _roots(text: str):
    if text in ("guide", "dense"):
        return text
    try:
        n = int(text)
    except ValueError:
        raise GroomfitError(f"--roots must be guide, dense or a number, not {text!r}") from None
    if n <= 0:
        raise GroomfitError("--roots must be positive")
    return n


def _params(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out[name] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise GroomfitError(f"--param wants NAME=NUMBER, got {item!r}")
    return out


def run(args) -> int:
    from apps.output import print_json
    from prior.synth import CATEGORIES, recipe

    for name in args.of or ():
        recipe(name)  # an unknown name fails here, in one line
    chosen = args.of or list(CATEGORIES)
    if args.list:
        if args.json:
            print_json(
                {
                    n: {"description": r.description, "params": r.params}
                    for n, r in CATEGORIES.items()
                }
            )
            return 0
        for name, r in CATEGORIES.items():
            ranges = ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in r.params.items())
            print(f"{name}\t{r.description}\t{ranges}")
        return 0
    if args.contact_sheet:
        from prior.synth.report import contact_sheet

        bar = tqdm(total=len(chosen), desc="contact sheet", unit="category", file=sys.stderr)
        img = contact_sheet(chosen, seed=args.seed, progress=lambda _: bar.update())
        bar.close()
        args.contact_sheet.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(args.contact_sheet), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise GroomfitError(f"{args.contact_sheet}: cannot write the image")
        print(f"wrote {args.contact_sheet}")
        return 0
    if args.stats:
        from prior.synth.report import category_statistics, file_statistics, statistics_markdown

        real = {path.name: file_statistics(path) for path in args.compare}
        bar = tqdm(total=len(chosen), desc="statistics", unit="category", file=sys.stderr)
        stats = category_statistics(seeds=range(args.seeds), progress=lambda _: bar.update(),
                                    categories=chosen)  # fmt: skip
        bar.close()
        if args.json:
            print_json({"categories": stats, "compare": real})
        else:
            print(statistics_markdown(stats, real), end="")
        return 0
    return _generate(args, print_json)


def _generate(args, print_json) -> int:
    from prior.formats import write_curves
    from prior.synth import generate

    if args.output is None:
        raise GroomfitError("--category needs -o FILE")
    groom = generate(args.category, args.seed, roots=_roots(args.roots), params=_params(args.param))
    args.output.parent.mkdir(parents=True, exist_ok=True)
    write_curves(
        args.output, groom.strands.to_curves(guide=args.roots == "guide"), units=args.units
    )
    summary = {
        "category": groom.category,
        "seed": groom.seed,
        "strands": len(groom.strands),
        "params": groom.params,
        "bald_texels": int(groom.baldness.sum()),
        "output": str(args.output),
    }
    if args.json:
        print_json(summary)
    else:
        params = ", ".join(f"{k}={v:.4g}" for k, v in groom.params.items())
        print(f"{groom.category} seed {groom.seed}: {summary['strands']} strands ({params})")
        print(f"wrote {args.output}")
    return 0
