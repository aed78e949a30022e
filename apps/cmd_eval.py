"""``groomfit eval prior``: metrics of the shipped prior."""

from __future__ import annotations

from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate the prior", description="Evaluate groomfit's models.")
    what = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    q = what.add_parser(
        "prior",
        help="strand-VAE and hairstyle-VAE metrics",
        description="Without --grooms: the held-out synthetic split (test seeds of every category; "
        "regenerated, or read from --data). With --grooms: the strand-VAE on every strand of those "
        "files (any readable format and frame; strands resampled to 100 points).",
    )
    q.add_argument(
        "--grooms", type=Path, nargs="+", help="groom files to evaluate the strand-VAE on"
    )
    q.add_argument("--data", type=Path, help="dataset folder whose test split to use")
    q.add_argument(
        "--per-category", type=int, default=10, help="held-out grooms per category (default 10)"
    )
    q.add_argument("--weights", type=Path, help="folder with strand_vae/hairstyle_vae.safetensors")
    q.add_argument("--json", action="store_true", help="print the metrics as JSON")
    q.set_defaults(run=run)


def run(args) -> int:
    from apps.cli import print_json
    from prior.evaluate import heldout_split, prior_metrics, strand_vae_metrics
    from prior.model import GroomPrior

    prior = GroomPrior.load(args.weights)
    if args.grooms:
        from prior.formats import read_curves
        from prior.strands import Strands

        strands = [Strands.from_curves(read_curves(p)).points.numpy() for p in args.grooms]
        metrics = strand_vae_metrics(prior, strands)
        metrics["grooms"] = len(strands)
        metrics["strands"] = int(sum(len(s) for s in strands))
    else:
        metrics = prior_metrics(prior, heldout_split(args.per_category, args.data))
    if args.json:
        print_json(metrics)
    else:
        for k, v in metrics.items():
            print(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")
    return 0
