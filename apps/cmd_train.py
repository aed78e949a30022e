"""``groomfit train strand-vae|hairstyle-vae|freq-pca --data DIR -o RUN``: train the priors.

Multi-process: ``torchrun --nproc_per_node N -m apps train ...`` (gloo on
CPU, NCCL on GPUs); only rank 0 writes files.
"""

from __future__ import annotations

from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train the strand-VAE, the hairstyle-VAE or the freq-pca prior",
        description="Train a network of the prior on a `groomfit dataset` folder. RUN gets "
        "checkpoint.pt (resumable with --resume), best.pt, log.csv, log.json, loss.png and, "
        "at the end, model.safetensors with the config and held-out metrics. --ship also "
        "copies the weights into prior/weights/ and updates its manifest.",
    )
    p.add_argument("network", choices=["strand-vae", "hairstyle-vae", "freq-pca"])
    p.add_argument(
        "--data", type=Path, required=True, help="dataset folder (groomfit dataset -o ...)"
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
    p.add_argument("--batch", type=int, help="batch size")
    p.add_argument("--lr", type=float, default=1e-3, help="initial learning rate (default 1e-3)")
    p.add_argument("--max-steps", type=int, default=20000)
    p.add_argument("--max-minutes", type=float, default=0.0, help="wall-clock budget (0 = none)")
    p.add_argument("--eval-every", type=int, default=250)
    p.add_argument(
        "--patience", type=int, default=4, help="evaluations without improvement before lr x0.1"
    )
    p.add_argument(
        "--position-weight",
        type=float,
        help="strand-VAE: weight of the position loss (0 = paper loss)",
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

    from apps.cli import print_json
    from prior.train.export import export_run
    from prior.train.loop import LoopConfig, distributed

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.network == "freq-pca":
        return _run_freq_pca(args)
    loop = LoopConfig(lr=args.lr, max_steps=args.max_steps, max_minutes=args.max_minutes,
                      eval_every=args.eval_every, plateau_patience=args.patience, seed=args.seed)  # fmt: skip
    if args.network == "strand-vae":
        from prior.strand_vae import StrandVAEConfig
        from prior.train.strand_vae import train_strand_vae

        cfg = StrandVAEConfig(representation=args.representation)
        if args.hidden:
            cfg.hidden = args.hidden
        if args.position_weight is not None:
            cfg.position_weight = args.position_weight
        model, state = train_strand_vae(
            args.data, args.output, cfg, loop, batch=args.batch or 2048, resume=args.resume
        )
    else:
        from prior import GroomfitError
        from prior.hairstyle_vae import HairstyleVAEConfig
        from prior.train.hairstyle_vae import train_hairstyle_vae

        if args.strand_vae is None:
            raise GroomfitError("hairstyle-vae needs --strand-vae WEIGHTS (a trained strand-VAE)")
        cfg = HairstyleVAEConfig()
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
        )
    rank, _ = distributed()
    if rank != 0:
        return 0
    strand_vae = model if args.network == "strand-vae" else _strand_vae_of(args.strand_vae)
    variant = "spatial" if strand_vae.cfg.representation == "spatial" else ""
    info = export_run(
        args.network, model, state, args.output, args.data, ship=args.ship, variant=variant
    )
    if args.json:
        print_json(info)
    else:
        metrics = ", ".join(f"{k} {v:.3f}" for k, v in info["metrics"].items())
        print(
            f"{args.network}: {state['step']} steps in {state['seconds'] / 60:.1f} min; best {metrics}"
        )
        print(f"wrote {info['weights']}")
    return 0


def _strand_vae_of(path):
    from prior.weights import load_strand_vae

    return load_strand_vae(path)


def _run_freq_pca(args) -> int:
    from apps.cli import print_json
    from prior import GroomfitError
    from prior.train.freq_pca import train_freq_pca

    if args.components < 1 or args.hairstyle_components < 1:
        raise GroomfitError("--components and --hairstyle-components must be >= 1")
    info = train_freq_pca(args.data, args.output, args.components, args.hairstyle_components,
                          seed=args.seed, ship=args.ship)  # fmt: skip
    if args.json:
        print_json(info)
    else:
        metrics = ", ".join(f"{k} {v:.3f}" for k, v in info["metrics"].items())
        print(f"freq-pca: fitted in {info['minutes']:.1f} min; {metrics}")
        print(f"wrote {info['weights']}")
    return 0
