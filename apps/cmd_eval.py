"""``groomfit eval prior``: metrics of the shipped prior; ``groomfit eval recon``:
point-wise precision/recall/F1 and Chamfer distance of a reconstructed groom."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

from prior import GroomfitError

_RESAMPLE_BLOCK = 1 << 20
"""Points (in or out) per block of strands that ``eval recon`` resamples at once."""
PROGRESS_DELAY_S = 3.0
"""Seconds of scoring before ``eval recon`` shows its progress bar (short runs print nothing)."""


def add_parser(sub) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate the prior or a reconstruction",
        description="Evaluate groomfit's models and reconstructions.",
    )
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
        "--smooth", action="store_true",
        help="with --grooms: resample each curve along the Catmull-Rom spline through its "
        "vertices instead of its straight segments (for coarse curves, e.g. 21 vertices)",
    )  # fmt: skip
    q.add_argument(
        "--per-category", type=int, default=10, help="held-out grooms per category (default 10)"
    )
    q.add_argument("--weights", type=Path, help="folder with strand_vae/hairstyle_vae.safetensors")
    q.add_argument(
        "--upsampler-per-category", type=int, default=2, metavar="N",
        help="held-out grooms per category for the upsamplers' penetration (default 2; 0 = skip)",
    )  # fmt: skip
    q.add_argument("--json", action="store_true", help="print the metrics as JSON")
    q.set_defaults(run=run)
    r = what.add_parser(
        "recon",
        help="precision/recall/F1 and Chamfer of a groom against ground truth",
        description="Point-wise precision, recall and F1 at (2 mm, 20 deg), (3 mm, 30 deg) and "
        "(4 mm, 40 deg) and the Chamfer distance (mm) of PRED against GT (the Neural Haircut "
        "protocol; definitions in recon/metrics/points.py). Both files are read in metres and must be "
        "in the same frame; points are matched to any nearby point, never by strand.",
    )
    r.add_argument("pred", type=Path, help="reconstructed groom (any readable format)")
    r.add_argument("gt", type=Path, help="ground-truth groom, in the same frame")
    r.add_argument(
        "--resample",
        type=int,
        default=100,
        metavar="L",
        help="resample every strand to L points by arc length first (default 100; "
        "0: score the stored vertices)",
    )
    r.add_argument(
        "--max-points",
        type=int,
        metavar="N",
        help="score a seeded random subset of at most N points per side (default: all)",
    )
    r.add_argument("--seed", type=int, default=0, help="seed of --max-points (default 0)")
    r.add_argument("--json", action="store_true", help="print the metrics as JSON")
    r.add_argument(
        "--quiet", action="store_true",
        help="no progress bar (by default one shows on stderr once scoring takes more than "
        f"{PROGRESS_DELAY_S:g} s; stdout holds only the metrics either way)",
    )  # fmt: skip
    r.set_defaults(run=run_recon)


def run(args) -> int:
    from prior.evaluate import heldout_split, prior_metrics, strand_vae_metrics
    from prior.model import GroomPrior

    prior = GroomPrior.load(args.weights)
    if args.smooth and not args.grooms:
        raise GroomfitError("--smooth resamples --grooms files; give --grooms")
    if args.grooms:
        from prior.formats import read_curves
        from prior.strands import Strands

        strands = [
            Strands.from_curves(read_curves(p), smooth=args.smooth).points.numpy()
            for p in args.grooms
        ]
        metrics = strand_vae_metrics(prior, strands)
        metrics["grooms"] = len(strands)
        metrics["strands"] = int(sum(len(s) for s in strands))
    else:
        metrics = prior_metrics(prior, heldout_split(args.per_category, args.data))
        if args.upsampler_per_category > 0:
            metrics |= _upsampler_metrics(args.upsampler_per_category)
    _report(metrics, args.json)
    return 0


def _upsampler_metrics(per_category: int) -> dict:
    """Penetration (per mille of strands, paper Table 4) after nearest, bilinear
    and the shipped neural upsampler (when its weights are there)."""
    import sys

    from prior.evaluate import upsampler_penetration
    from prior.upsampler import WEIGHTS_FILE, shipped_upsampler
    from prior.weights import WEIGHTS_DIR

    model = shipped_upsampler() if (WEIGHTS_DIR / WEIGHTS_FILE).is_file() else None
    if model is None:
        print("no upsampler weights: upsampler_penetration_permille left out", file=sys.stderr)
    m = upsampler_penetration(model, per_category)["mean"]
    out = {"nn_penetration_permille": m["nearest_strand"],
           "bilinear_penetration_permille": m["bilinear_strand"]}  # fmt: skip
    if model is not None:
        out["upsampler_penetration_permille"] = m["neural_strand"]
    return out


def run_recon(args) -> int:
    from prior.formats import read_curves
    from recon.metrics import scores

    if args.resample == 1 or args.resample < 0:
        raise GroomfitError(f"--resample must be 0 or at least 2, not {args.resample}")
    grooms, sizes = [], {}
    for name, path in (("pred", args.pred), ("gt", args.gt)):
        curves = read_curves(path)
        if args.resample:
            groom = _resampled(curves, args.resample)
        elif (curves.counts < 2).any():
            raise GroomfitError(f"{path}: strands with fewer than 2 vertices; use --resample")
        else:
            groom = curves
        grooms.append(groom)
        sizes[f"{name}_strands"] = len(curves)
        sizes[f"{name}_points"] = len(curves) * args.resample or len(curves.points)
        del curves  # before reading the next file
    with _progress_bar(args.quiet) as progress:
        found = scores(*grooms, max_points=args.max_points, seed=args.seed, progress=progress)
    _report({**found, **sizes}, args.json)
    return 0


def _resampled(curves, num_points: int):
    """``(N, num_points, 3)`` float64: every strand resampled by arc length, a
    block of strands at a time (at once, 150K strands took 2.5 GB of temporaries).

    Each block gets :func:`prior.strands.resample_polylines` of its own, which
    lays its polylines end to end on one arc-length axis: the points differ from
    one call on the whole groom by rounding only (at most 5e-11 m on the demo's
    150K strands, far below float32 rounding at the scale of a head)."""
    import numpy as np

    from prior.strands import resample_polylines

    counts = np.asarray(curves.counts, dtype=np.int64)
    ends = np.cumsum(counts)
    out = np.empty((len(counts), num_points, 3))
    per_block = max(1, _RESAMPLE_BLOCK // num_points)  # strands, by the points out
    s = 0
    while s < len(counts):
        first = ends[s] - counts[s]  # and by the vertices in
        e = min(s + per_block, int(np.searchsorted(ends, first + _RESAMPLE_BLOCK, "right")))
        e = max(e, s + 1)
        vertices = curves.points[first : ends[e - 1]]
        out[s:e] = resample_polylines(vertices, counts[s:e], num_points)[0]
        s = e
    return out


@contextmanager
def _progress_bar(quiet: bool):
    """A ``progress(done, total)`` callback for :func:`recon.metrics.scores` that
    draws a tqdm bar (points scored, rate, ETA) on stderr, as the other long
    commands do, once scoring has taken ``PROGRESS_DELAY_S``; None when ``quiet``."""
    if quiet:
        yield None
        return
    import sys

    from tqdm import tqdm

    # Not a terminal (a log file): an update every 30 s or so rather than a
    # redrawn bar (maxinterval: tqdm's monitor thread would redraw every 10 s).
    every = 0.5 if sys.stderr.isatty() else 30.0
    bar = tqdm(desc="scoring", unit="pt", unit_scale=True, file=sys.stderr,
               delay=PROGRESS_DELAY_S, mininterval=every, maxinterval=max(10.0, every))  # fmt: skip

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        yield progress
    finally:
        bar.close()


def _report(metrics: dict, as_json: bool) -> None:
    """Print ``metrics`` as JSON or as ``key: value`` lines."""
    from apps.output import print_json

    if as_json:
        print_json(metrics)
    else:
        for k, v in metrics.items():
            print(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")
