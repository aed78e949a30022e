"""``groomfit convert IN OUT``: convert a groom between file formats."""

from __future__ import annotations

from pathlib import Path

from prior.formats import READ_EXTENSIONS, WRITE_EXTENSIONS, read_curves_with_units, write_curves
from prior.formats.common import UNIT_SCALE, FormatError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "convert",
        help="convert a groom between file formats",
        description="Convert a groom file. Formats follow the extensions. "
        f"Reads {' '.join(READ_EXTENSIONS)}; writes {' '.join(WRITE_EXTENSIONS)}. "
        "Points are kept exactly (float32); units are converted.",
    )
    p.add_argument("input", type=Path, help="groom file to read")
    p.add_argument("output", type=Path, help="groom file to write")
    p.add_argument(
        "--units", default="m", choices=["m", "cm", "mm"],
        help="units of the written file (default m; cm for Unreal and Blender's scene scale)",
    )  # fmt: skip
    p.add_argument(
        "--from-units", default=None, choices=["m", "cm", "mm"],
        help="units of the input, overriding what the file says or the guess from its size",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print counts as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    from apps.output import print_json

    curves, scale, how = read_curves_with_units(args.input, units=args.from_units)
    names = {v: k for k, v in UNIT_SCALE.items()}
    in_units = names.get(scale, f"{scale:g} m")
    try:
        args.output.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FormatError(args.output, f"cannot make its folder ({e.strerror})") from None
    write_curves(args.output, curves, units=args.units)
    summary = {
        "strands": len(curves),
        "points": int(curves.counts.sum()),
        "input_units": in_units,
        "input_units_source": how,
        "units": args.units,
        "output": str(args.output),
    }
    if args.json:
        print_json(summary)
    else:
        if how == "guessed":
            print(
                f"input units: {in_units} (guessed from the groom's size; override with --from-units)"
            )
        print(
            f"wrote {args.output}: {summary['strands']} strands, {summary['points']} points ({args.units})"
        )
    return 0
