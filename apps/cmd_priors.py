"""``groomfit priors``: the hair priors ``groomfit reconstruct --prior`` can fit."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser(
        "priors",
        help="list the hair priors (built in and from the groomfit.priors entry point)",
        description="List every prior `groomfit reconstruct --prior NAME` and `groomfit bench "
        "--priors` accept: the built-in ones and those third-party packages register under the "
        "`groomfit.priors` entry point. --check loads each one and reports its sizes.",
    )
    p.add_argument("--check", action="store_true", help="load each prior and show its sizes")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    from apps.output import print_json
    from prior import GroomfitError
    from prior.registry import describe_priors, load_prior

    rows = []
    for name, what in describe_priors():
        row = {"name": name, "description": what}
        if args.check:
            try:
                prior = load_prior(name)
                row |= {"hairstyle_size": prior.hairstyle_size, "strand_size": prior.strand_size,
                        "guides": len(prior.texels)}  # fmt: skip
            except GroomfitError as e:
                row["error"] = str(e)
        rows.append(row)
    if args.json:
        print_json(rows)
        return 0
    for r in rows:
        extra = ""
        if "error" in r:
            extra = f"  [cannot load: {r['error']}]"
        elif "hairstyle_size" in r:
            extra = f"  [H {r['hairstyle_size']}, D {r['strand_size']}, {r['guides']} guides]"
        print(f"{r['name']:12s} {r['description']}{extra}")
    return 0
