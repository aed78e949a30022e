"""``groomfit train strand-vae|hairstyle-vae|freq-pca --data DIR -o RUN`` and
``groomfit train upsampler -o RUN``: train the priors and the neural upsampler.

Multi-process: ``torchrun --nproc_per_node N -m apps train ...`` (gloo on
CPU, NCCL on GPUs); only rank 0 writes files.
"""

from __future__ import annotations

import sys
from pathlib import Path

from prior import GroomfitError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train the strand-VAE, the hairstyle-VAE, the freq-pca prior or the upsampler",
        description="Train a network of the prior on a `groomfit dataset` folder (the "
        "upsampler makes its own guide/dense recipe pairs in RUN/pairs/). RUN gets "
        "checkpoint.pt (resumable with --resume), best.pt, log.csv, log.json, loss.png and, "
        "at the end, model.safetensors with the config and held-out metrics. --ship also "
        "copies the weights into prior/weights/ and updates its manifest.",
    )
    p.add_argument("network", choices=["strand-vae", "hairstyle-vae", "freq-pca", "upsampler"])
    p.add_argument(
        "--data", type=Path, help="dataset folder (groomfit dataset -o ...); not for the upsampler"
    )
    p.add_argument("-o", "--output", type=Path, required=True, help="run folder")
    p.add_argument("--resume", action="store_true", help="continue the run in the output folder")
    p.add_argument(
        "--strand-vae",
        type=Path,
        help="hairstyle-vae: the trained strand-VAE weights (.safetensors)",
    )
    p.add_argument("--hidden", type=int, help="strand-VAE hidden width (default 256; paper 1024)")
    p.add_argument(
        "--representation", choices=["frequency", "spatial"], default="frequency",
        help="strand-VAE: the frequency code (default, the shipped prior) or root-relative "
        "points (the paper's spatial ablation; --ship puts it in prior/weights/spatial/)",
    )  # fmt: skip
    p.add_argument(
        "--channels",
        type=int,
        help="hairstyle-VAE wide channels, narrow = half (default 128; paper 2048/512)",
    )
    p.add_argument("--components", type=int, default=64,
                   help="freq-pca: principal components per strand (default 64)")  # fmt: skip
    p.add_argument("--hairstyle-components", type=int, default=64,
                   help="freq-pca: principal components of the guide map (default 64)")  # fmt: skip
    p.add_argument("--grooms-per-category", type=int, default=4,
                   help="upsampler: training pairs per recipe category (default 4)")  # fmt: skip
    p.add_argument("--crop", type=int, nargs=2, default=(64, 96), metavar=("H", "W"),
                   help="upsampler: training crop of the 216x288 map (default 64 96)")  # fmt: skip
    p.add_argument("--width", type=int, help="upsampler: channels (default 32; paper 128)")
    p.add_argument("--kernel", type=int, help="upsampler: large kernel size (default 5; paper 13)")
    p.add_argument("--gan-weight", type=float, default=1.0,
                   help="upsampler: weight of the adversarial term (0 = supervised only)")  # fmt: skip
    p.add_argument("--rec-weight", type=float, default=0.1,
                   help="upsampler: weight of the L1 term to the true dense strands "
                   "(0 = the paper's pure GAN)")  # fmt: skip
    p.add_argument("--pen-weight", type=float,
                   help="upsampler: weight of the mean depth (mm) of generated strands inside "
                   "the head (default 1); hairstyle-vae: the same for the strands of random "
                   "samples (default 0.1); 0 = off")  # fmt: skip
    p.add_argument("--input-noise", type=float, default=0.25,
                   help="hairstyle-vae: std of the noise on the encoder's standardised input "
                   "(denoising; 0 = off)")  # fmt: skip
    p.add_argument("--categories", nargs="+", metavar="NAME",
                   help="upsampler: train (and evaluate) on these recipe categories only")  # fmt: skip
    p.add_argument("--workers", type=int, default=1,
                   help="upsampler: processes generating the pairs (default 1)")  # fmt: skip
    p.add_argument("--batch", type=int, help="batch size")
    p.add_argument("--lr", type=float,
                   help="initial learning rate (default 1e-3; upsampler: fixed 1e-4)")  # fmt: skip
    p.add_argument("--max-steps", type=int, default=20000)
    p.add_argument("--max-minutes", type=float, default=0.0, help="wall-clock budget (0 = none)")
    p.add_argument("--eval-every", type=int, default=250)
    p.add_argument(
        "--patience",
        type=int,
        help="evaluations without improvement before lr x0.1 (default 4; upsampler: no decay)",
    )
    p.add_argument(
        "--decay-at", type=int, nargs="+", metavar="STEP",
        help="lr x0.1 at these steps instead of on plateaus (reruns then take the same "
        "path on any machine)",
    )  # fmt: skip
    p.add_argument(
        "--local-weight",
        type=float,
        help="strand-VAE: weight of the segment-vector loss (mm; 0 = off)",
    )
    p.add_argument(
        "--position-weight",
        type=float,
        help="strand-VAE: weight of the position loss (0 = paper loss)",
    )
    p.add_argument(
        "--no-augment",
        action="store_true",
        help="strand-VAE: train on the strands as they are, without the random bends, "
        "scalings and curls of prior/strand_augment.py",
    )
    p.add_argument(
        "--select-on",
        choices=["validation", "test"],
        default="validation",
        help="VAEs: pick the checkpoint on validation grooms carved from train (default), "
        "or train on all of train and pick on the test split, as the runs before the "
        "validation split did",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, help="torch CPU threads")
    p.add_argument(
        "--ship",
        action="store_true",
        help="copy the weights into prior/weights/ (manifest updated)",
    )
    p.add_argument("--json", action="store_true", help="print the final metrics as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    import torch

    from prior.train.export import export_run
    from prior.train.loop import LoopConfig, distributed

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.network == "upsampler":
        return _run_upsampler(args)
    if args.data is None:
        raise GroomfitError(f"{args.network} needs --data DIR (a `groomfit dataset` folder)")
    if args.network == "freq-pca":
        return _run_freq_pca(args)
    loop = LoopConfig(lr=1e-3 if args.lr is None else args.lr, max_steps=args.max_steps,
                      max_minutes=args.max_minutes, eval_every=args.eval_every,
                      plateau_patience=4 if args.patience is None else args.patience,
                      decay_at=tuple(args.decay_at or ()), seed=args.seed)  # fmt: skip
    if args.decay_at and args.patience is not None:
        raise GroomfitError("--patience is for the plateau schedule; drop it with --decay-at")
    if args.network == "strand-vae":
        from prior.strand_augment import AugmentConfig
        from prior.strand_vae import StrandVAEConfig
        from prior.train.strand_vae import train_strand_vae

        cfg = StrandVAEConfig(representation=args.representation)
        if args.hidden:
            cfg.hidden = args.hidden
        if args.position_weight is not None:
            cfg.position_weight = args.position_weight
        if args.local_weight is not None:
            cfg.local_weight = args.local_weight
        augment = None if args.no_augment else AugmentConfig()
        model, state = train_strand_vae(args.data, args.output, cfg, loop,
                                        batch=args.batch or 2048, resume=args.resume,
                                        augment=augment, select_on=args.select_on)  # fmt: skip
    else:
        from prior.hairstyle_vae import HairstyleVAEConfig
        from prior.train.hairstyle_vae import train_hairstyle_vae

        if args.strand_vae is None:
            raise GroomfitError("hairstyle-vae needs --strand-vae WEIGHTS (a trained strand-VAE)")
        cfg = HairstyleVAEConfig(input_noise=args.input_noise)
        if args.pen_weight is not None:
            cfg.sample_pen_weight = args.pen_weight
        if cfg.sample_pen_weight < 0 or cfg.input_noise < 0:
            raise GroomfitError("--pen-weight and --input-noise must be >= 0")
        if args.channels:
            cfg.wide, cfg.narrow = args.channels, max(args.channels // 2, 1)
        model, state = train_hairstyle_vae(
            args.data,
            args.output,
            args.strand_vae,
            cfg,
            loop,
            batch=args.batch or 32,
            resume=args.resume,
            select_on=args.select_on,
        )
    rank, _ = distributed()
    if rank != 0:
        return 0
    strand_vae = model if args.network == "strand-vae" else _strand_vae_of(args.strand_vae)
    variant = "spatial" if strand_vae.cfg.representation == "spatial" else ""
    info = export_run(
        args.network, model, state, args.output, args.data, ship=args.ship, variant=variant
    )
    return _report(info, args, f"{state['step']} steps in {state['seconds'] / 60:.1f} min; best")


def _report(info: dict, args, summary: str) -> int:
    """Print the exported run's metadata (``--json``) or a two-line summary."""
    from apps.output import print_json

    if args.json:
        print_json(info)
    else:
        metrics = ", ".join(f"{k} {v:.3f}" for k, v in info["metrics"].items())
        print(f"{args.network}: {summary} {metrics}")
        print(f"wrote {info['weights']}")
    return 0


def _strand_vae_of(path):
    from prior.weights import load_strand_vae

    return load_strand_vae(path)


def _run_freq_pca(args) -> int:
    from prior.train.freq_pca import train_freq_pca

    if args.components < 1 or args.hairstyle_components < 1:
        raise GroomfitError("--components and --hairstyle-components must be >= 1")
    info = train_freq_pca(args.data, args.output, args.components, args.hairstyle_components,
                          seed=args.seed, ship=args.ship)  # fmt: skip
    return _report(info, args, f"fitted in {info['minutes']:.1f} min;")


def _run_upsampler(args) -> int:
    from prior.evaluate import upsampler_penetration
    from prior.synth import CATEGORIES
    from prior.train.loop import LoopConfig, distributed
    from prior.train.upsampler import UpsamplerLossConfig, export_upsampler, train_upsampler
    from prior.upsampler import UpsamplerConfig

    if args.data is not None:
        raise GroomfitError("the upsampler makes its own training pairs; drop --data")
    unknown = sorted(set(args.categories or []) - set(CATEGORIES))
    if unknown:
        raise GroomfitError(
            f"unknown categories {', '.join(unknown)}; known: {', '.join(CATEGORIES)}"
        )
    if args.grooms_per_category < 1 or min(args.crop) < 8:
        raise GroomfitError("--grooms-per-category must be >= 1 and --crop at least 8 8")
    cfg = UpsamplerConfig()
    if args.width is not None:
        cfg.width = args.width
    if args.kernel is not None:
        cfg.kernel = args.kernel
    cfg.validate()
    if args.batch is not None and args.batch < 1:
        raise GroomfitError(f"--batch must be >= 1, not {args.batch}")
    loss = UpsamplerLossConfig(gan_weight=args.gan_weight, rec_weight=args.rec_weight,
                               pen_weight=1.0 if args.pen_weight is None else args.pen_weight)  # fmt: skip
    if loss.gan_weight < 0 or loss.rec_weight < 0 or loss.gan_weight + loss.rec_weight == 0:
        raise GroomfitError("--gan-weight and --rec-weight must be >= 0, not both 0")
    if loss.pen_weight < 0:
        raise GroomfitError(f"--pen-weight must be >= 0, not {loss.pen_weight}")
    loop = LoopConfig(lr=1e-4 if args.lr is None else args.lr, max_steps=args.max_steps,
                      max_minutes=args.max_minutes, eval_every=args.eval_every,
                      plateau_patience=10**9 if args.patience is None else args.patience,
                      seed=args.seed)  # fmt: skip
    model, state = train_upsampler(args.output, cfg, loss, loop, per_category=args.grooms_per_category,
                                   batch=args.batch or 4, crop=tuple(args.crop),
                                   workers=args.workers, resume=args.resume,
                                   categories=args.categories)  # fmt: skip
    rank, _ = distributed()
    if rank != 0:
        return 0
    print("penetration on the held-out recipe grooms ...", file=sys.stderr)
    info = export_upsampler(model, state, args.output, ship=args.ship,
                            penetration=upsampler_penetration(model, categories=args.categories),
                            categories=args.categories)  # fmt: skip
    return _report(info, args, f"{state['step']} steps in {state['seconds'] / 60:.1f} min;")
