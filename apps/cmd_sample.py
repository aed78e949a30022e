"""``groomfit sample`` and ``groomfit interpolate``: grooms from the prior's latent space."""

from __future__ import annotations

import sys
from pathlib import Path

from apps.cmd_densify import add_refine_flags


def add_parser(sub) -> None:
    p = sub.add_parser("sample", help="sample a groom from the prior",
                       description="Draw a hairstyle code with --seed and decode its guide strands, bent "
                       "out of the head by the penetration correction of paper App. C (--no-penetration: as decoded).")  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--codes", type=Path, metavar="FILE",
                   help="decode the fitted codes.safetensors of `groomfit reconstruct` instead of "
                   "drawing a sample (edit it, e.g. with --densify flags)")  # fmt: skip
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        help="groom file (.usd .abc .ply .hair .data ...)",
    )
    p.add_argument("--units", default="m", choices=["m", "cm", "mm"])
    p.add_argument("--weights", type=Path, help="folder with the weights (default: shipped)")
    p.add_argument("--densify", action="store_true",
                   help="write the densified groom (~150K strands; the flags below, with --seed "
                   "seeding the refinement too) instead of the guides")  # fmt: skip
    add_refine_flags(p, seed=False)
    p.set_defaults(run=run_sample)
    q = sub.add_parser("interpolate", help="interpolate between two grooms in the hairstyle latent space",
                       description="Encode two guide grooms (files, or sample seeds as seed:N) and write "
                       "K grooms along the line between their hairstyle codes.")  # fmt: skip
    q.add_argument("a", help="groom file, seed:N or a codes.safetensors")
    q.add_argument("b", help="groom file, seed:N or a codes.safetensors")
    q.add_argument(
        "--steps", type=int, default=5, help="grooms to write, ends included (default 5)"
    )
    q.add_argument("-o", "--output", type=Path, required=True, help="folder for step_00.usda ...")
    q.add_argument(
        "--format", default="usda", help="file extension of the written grooms (default usda)"
    )
    q.add_argument("--weights", type=Path)
    q.add_argument("--refine", type=int, default=200, metavar="N",
                   help="steps that move a groom file's encoded code towards its guides (default "
                   "200, a few seconds; 0: the encoder's code alone, which lands far off for hair "
                   "unlike the training grooms)")  # fmt: skip
    q.add_argument("--no-penetration", action="store_true",
                   help="write the decoded guides as they are, without bending them out of the head")  # fmt: skip
    q.set_defaults(run=run_interpolate)


def _write(prior, h, path: Path, units: str = "m", penetration: bool = True) -> int:
    from prior.formats import write_curves

    guides = prior.decode(h)
    if penetration:
        guides = guides.out_of_head(prior.head)[0]
    groom = guides.groom(0)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_curves(path, groom.to_curves(guide=True), units=units)
    return len(groom)


def _code(prior, spec: str, refine: int = 0):
    """A hairstyle code from ``seed:N``, a codes file or a guide groom file on the
    template head (encoded, then ``refine`` steps of :meth:`GroomPrior.refine_code`)."""
    import numpy as np
    import torch
    from scipy.spatial import cKDTree

    from prior import GroomfitError
    from prior.formats import read_curves
    from prior.strands import Strands

    if spec.endswith(".safetensors"):
        codes = _groomgen_codes(spec)
        if "h" not in codes:
            raise GroomfitError(f"{spec}: holds no hairstyle code h")
        return codes["h"]
    if spec.startswith("seed:"):
        try:
            return prior.sample(int(spec[5:]))
        except ValueError:
            raise GroomfitError(f"{spec!r}: seed:N needs an integer") from None
    s = Strands.from_curves(read_curves(spec)).points
    # put each guide on the scalp texel nearest its root; texels without one are bald
    roots = prior.roots.numpy()
    dist, idx = cKDTree(s[:, 0].numpy()).query(roots)
    if np.median(dist) > 0.01:
        raise GroomfitError(
            f"{spec}: its roots are not on the template head's guide texels (median {np.median(dist) * 1000:.0f} mm away)"
        )
    strands = s[torch.from_numpy(idx)][None]
    present = torch.from_numpy(dist < 0.01)[None]
    return prior.encode(strands, present, refine=refine)


def _groomgen_codes(path):
    """The tensors of a codes file fitted with the ``groomgen`` prior (sample and
    interpolate work in its hairstyle space; ``groomfit densify`` takes any prior's)."""
    from prior import GroomfitError
    from prior.model import read_codes

    codes, meta = read_codes(path)
    if meta["prior"] != "groomgen":
        raise GroomfitError(
            f"{path}: fitted with the {meta['prior']!r} prior; sample and interpolate use the "
            "groomgen prior's codes (densify it with `groomfit densify`)"
        )
    return codes


def _guides(prior, args):
    """The guides ``groomfit sample`` writes: the fitted codes, or a sample."""
    if args.codes is not None:
        return prior.decode_codes(_groomgen_codes(args.codes))
    return prior.decode(prior.sample(args.seed))


def _what(args) -> str:
    return f"codes {args.codes}" if args.codes is not None else f"sample seed {args.seed}"


def run_sample(args) -> int:
    import time

    import torch

    from apps.output import print_json
    from prior.formats import write_curves
    from prior.model import GroomPrior

    t0 = time.perf_counter()
    prior = GroomPrior.load(args.weights)
    if args.densify:
        from apps.cmd_densify import check_output, config_from_args, densify, write_and_report
        from prior.guide_grid import guide_map

        check_output(args.output)
        cfg = config_from_args(args)
        with torch.no_grad():
            t = time.perf_counter()
            gmap = guide_map(_guides(prior, args), head=prior.head)
            decode_s = time.perf_counter() - t
            print(f"{_what(args)}: {int(gmap.present.sum())} guides in {decode_s:.1f} s",
                  file=sys.stderr, flush=True)  # fmt: skip
            groom, summary = densify(gmap, args, cfg, head=prior.head)
        summary["seconds"] = {"decode": decode_s, **summary["seconds"]}
        summary["seed"] = args.seed
        write_and_report(groom, summary, args, t0)
        return 0
    with torch.no_grad():
        guides, bent = _guides(prior, args), 0
        if not args.no_penetration:  # densify corrects its dense strands itself
            guides, report = guides.out_of_head(prior.head)
            bent = report["bent"]
        groom = guides.groom(0)
        args.output.parent.mkdir(parents=True, exist_ok=True)
        write_curves(args.output, groom.to_curves(guide=True), units=args.units)
    n = len(groom)
    if args.json:
        print_json({"seed": args.seed, "strands": n, "bent_out_of_head": bent,
                    "output": str(args.output)})  # fmt: skip
    else:
        print(
            f"{_what(args)}: {n} guide strands ({bent} bent out of the head); wrote {args.output}"
        )
    return 0


def run_interpolate(args) -> int:
    import torch

    from prior import GroomfitError
    from prior.model import GroomPrior

    if args.steps < 2:
        raise GroomfitError("--steps must be at least 2")
    if args.refine < 0:
        raise GroomfitError(f"--refine must be >= 0, not {args.refine}")
    prior = GroomPrior.load(args.weights)
    with torch.no_grad():
        ha, hb = _code(prior, args.a, args.refine), _code(prior, args.b, args.refine)
        for i in range(args.steps):
            t = i / (args.steps - 1)
            path = args.output / f"step_{i:02d}.{args.format.lstrip('.')}"
            _write(prior, prior.interpolate(ha, hb, t), path,
                   penetration=not args.no_penetration)  # fmt: skip
            print(f"t={t:.2f}: wrote {path}")
    return 0
