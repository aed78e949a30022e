"""Training the hairstyle-VAE on latent-maps made by a frozen strand-VAE
(``groomfit train hairstyle-vae``), with horizontal-mirror augmentation,
denoising input noise and a penetration term on random samples (see
:mod:`prior.hairstyle_vae`); checkpoints are picked on a validation split
carved from train."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from prior.evaluate import evaluate_hairstyle_vae
from prior.hairstyle_vae import (
    HairstyleVAE,
    HairstyleVAEConfig,
    hairstyle_vae_loss,
    sample_penetration_mm,
)
from prior.head import GUIDE_RES, template_head
from prior.latent_maps import MapData, map_data_from_split, scalp_mask
from prior.strand_vae import StrandVAE
from prior.synth.dataset import SplitData, load_split, read_manifest, selection_split
from prior.train.loop import BatchSchedule, LoopConfig, distributed, load_best, run_loop, step_seed
from prior.weights import load_strand_vae


def map_data(source, split: str, strand_vae: StrandVAE, mirror: bool) -> MapData:
    """Latent maps of a dataset folder's split (or of loaded grooms)."""
    d = source if isinstance(source, SplitData) else load_split(source, split)
    return map_data_from_split(d, strand_vae, mirror)


def train_hairstyle_vae(
    data_dir: str | Path,
    out_dir: str | Path,
    strand_vae_weights: str | Path,
    cfg: HairstyleVAEConfig | None = None,
    loop: LoopConfig | None = None,
    batch: int = 32,
    resume: bool = False,
    select_on: str = "validation",
    pen_samples: int = 4,
    pen_texels: int = 128,
) -> tuple[HairstyleVAE, dict]:
    """Train on a frozen strand-VAE; ``select_on`` as in
    :func:`prior.train.strand_vae.train_strand_vae`. The penetration term
    decodes ``pen_samples`` random codes per step and grows ``pen_texels``
    random guide texels of each (the same for all samples of a step)."""
    cfg, loop = cfg or HairstyleVAEConfig(), loop or LoopConfig()
    manifest = read_manifest(data_dir)
    rank, world = distributed()
    torch.manual_seed(loop.seed)
    strand_vae = load_strand_vae(strand_vae_weights).eval()
    for p in strand_vae.parameters():
        p.requires_grad_(False)
    fit, held = selection_split(data_dir, select_on)
    train = map_data(fit, "train", strand_vae, mirror=True)
    val = map_data(held, "train", strand_vae, mirror=False)
    scalp = scalp_mask()
    model = HairstyleVAE(cfg)
    hair = (train.maps.abs().sum(1) > 0).flatten()
    model.set_normalisation(train.maps.permute(0, 2, 3, 1).reshape(-1, cfg.strand_latent)[hair])
    schedule = BatchSchedule(len(train.maps), batch, loop.seed, rank, world)
    gen = torch.Generator()
    head = template_head()
    guides = head.scalp(GUIDE_RES)
    texels = torch.from_numpy(np.argwhere(guides.mask))
    roots = torch.from_numpy(guides.positions[guides.mask]).float()
    penetrating = cfg.sample_pen_weight > 0 and pen_samples > 0 and batch > 1

    def step(m, i: int) -> dict[str, torch.Tensor]:
        # the noise is a function of the step, so a resumed run is exact
        gen.manual_seed(step_seed(loop.seed, i, rank))
        idx = torch.from_numpy(schedule(i))
        lm, bald = train.maps[idx], train.baldness[idx]
        noisy = lm
        if cfg.input_noise > 0:
            noise = torch.randn(lm.shape, generator=gen) * model.map_std[:, None, None]
            noisy = lm + cfg.input_noise * noise
        eps = torch.randn(pen_samples, cfg.latent, generator=gen) if penetrating else None
        m_hat, b_hat, mu, logvar = m(noisy, bald, scalp, generator=gen, sample_eps=eps)
        n = len(lm)
        losses = hairstyle_vae_loss(cfg, model, m_hat[:n], b_hat[:n], lm, bald, scalp, mu, logvar)
        if penetrating:
            pick = torch.randperm(len(texels), generator=gen)[:pen_texels]
            losses["sample_pen"] = sample_penetration_mm(
                strand_vae, m_hat[n:], b_hat[n:], roots[pick], texels[pick], head.sdf
            )
            losses["total"] = losses["total"] + cfg.sample_pen_weight * losses["sample_pen"]
        return losses

    def evaluate(m) -> dict[str, float]:
        r = evaluate_hairstyle_vae(model, strand_vae, val)
        return {"val": r["pos_err_mm"], **r}

    config = {"model": asdict(cfg), "loop": asdict(loop), "batch": batch, "data": manifest,
              "strand_vae": str(strand_vae_weights)}  # fmt: skip
    state = run_loop(model, step, evaluate, Path(out_dir), loop, "hairstyle-vae", config, resume,
                     plot_keys=("total", "latent_map", "baldness", "sample_pen", "val"))  # fmt: skip
    load_best(model, Path(out_dir))
    fit_code_distribution(model, train)
    state["metrics_split"] = select_on
    return model, state


@torch.no_grad()
def fit_code_distribution(model: HairstyleVAE, train: MapData, batch: int = 256) -> None:
    """Store the mean/std of the training grooms' codes for sampling."""
    model.eval()
    scalp = scalp_mask()
    mus = [model.encode(train.maps[s : s + batch], train.baldness[s : s + batch], scalp)[0]
           for s in range(0, len(train.maps), batch)]  # fmt: skip
    model.set_code_distribution(torch.cat(mus))
