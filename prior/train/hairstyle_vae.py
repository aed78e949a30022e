"""Training the hairstyle-VAE on latent-maps made by a frozen strand-VAE
(``groomfit train hairstyle-vae``), with horizontal-mirror augmentation."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from prior.eval_metrics import strand_errors_mm
from prior.hairstyle_vae import MAP_SIZE, HairstyleVAE, HairstyleVAEConfig, hairstyle_vae_loss
from prior.head import GUIDE_RES, template_head
from prior.strand_vae import StrandVAE
from prior.synth.dataset import SplitData, load_split, read_manifest
from prior.train.loop import BatchSchedule, LoopConfig, distributed, load_best, run_loop, step_seed
from prior.weights import load_strand_vae

BALD_THRESHOLD = 0.8  # baldness IoU threshold (paper Sec. 4.2)


@dataclass
class MapData:
    """Latent-maps ``(G, 64, 24, 32)``, baldness ``(G, 1, 24, 32)``, the
    ground-truth split they came from and each map's (groom, mirrored) source."""

    maps: torch.Tensor
    baldness: torch.Tensor
    split: SplitData
    mirrored: bool


def mirror_split(d: SplitData) -> SplitData:
    """The left/right mirror of every groom: x -> -x, texel (r, c) -> (r, W-1-c)."""
    index = {tuple(t): i for i, t in enumerate(d.texels)}
    perm = np.array([index[(r, GUIDE_RES[1] - 1 - c)] for r, c in d.texels])
    strands = d.strands[:, perm].copy()
    strands[..., 0] *= -1.0
    return SplitData(
        strands, d.present[:, perm], d.baldness[:, :, ::-1].copy(), d.category, d.seeds, d.texels
    )


@torch.no_grad()
def strand_latents(strand_vae: StrandVAE, d: SplitData, batch: int = 16384) -> torch.Tensor:
    """``(G, T, 64)`` strand-VAE means of every present strand (zeros elsewhere)."""
    rel = torch.from_numpy(np.ascontiguousarray(d.strands - d.strands[:, :, :1]))
    flat = rel[torch.from_numpy(d.present)]
    out = []
    for s in range(0, len(flat), batch):
        out.append(strand_vae.encode_strands(flat[s : s + batch])[0])
    z = torch.zeros(d.strands.shape[:2] + (strand_vae.cfg.latent,))
    z[torch.from_numpy(d.present)] = torch.cat(out)
    return z


def to_maps(latents: torch.Tensor, d: SplitData) -> tuple[torch.Tensor, torch.Tensor]:
    g, _, c = latents.shape
    maps = torch.zeros(g, c, *MAP_SIZE)
    maps[:, :, d.texels[:, 0], d.texels[:, 1]] = latents.transpose(1, 2)
    bald = torch.from_numpy(d.baldness.astype(np.float32))[:, None]
    return maps, bald


def map_data(folder, split: str, strand_vae: StrandVAE, mirror: bool) -> MapData:
    return map_data_from_split(load_split(folder, split), strand_vae, mirror)


def map_data_from_split(d: SplitData, strand_vae: StrandVAE, mirror: bool = False) -> MapData:
    maps, bald = to_maps(strand_latents(strand_vae, d), d)
    if mirror:
        md = mirror_split(d)
        m2, b2 = to_maps(strand_latents(strand_vae, md), md)
        maps, bald = torch.cat([maps, m2]), torch.cat([bald, b2])
    return MapData(maps, bald, d, mirror)


def scalp_mask() -> torch.Tensor:
    return torch.from_numpy(template_head().scalp(GUIDE_RES).mask.astype(np.float32))


@torch.no_grad()
def evaluate_hairstyle_vae(
    model: HairstyleVAE, strand_vae: StrandVAE, data: MapData
) -> dict[str, float]:
    """Guide errors (mm), baldness IoU at 0.8 and relative messiness on ``data`` (unmirrored grooms)."""
    from prior.groom_stats import messiness

    model.eval()
    scalp = scalp_mask()
    d = data.split
    g = len(d.strands)
    mu, _ = model.encode(data.maps[:g], data.baldness[:g], scalp)
    m_hat, b_hat = model.decode(mu)
    lat = m_hat[:, :, d.texels[:, 0], d.texels[:, 1]].transpose(1, 2)  # (G, T, 64)
    roots = torch.from_numpy(d.strands[:, :, 0])
    pred = strand_vae.decode_strands(lat, roots)
    gt = torch.from_numpy(d.strands)
    pos, loc = strand_errors_mm(pred, gt)
    present = torch.from_numpy(d.present)
    per_groom = lambda v: float(((v * present).sum(1) / present.sum(1)).mean())  # noqa: E731
    bald_pred = torch.sigmoid(b_hat[:, 0]) > BALD_THRESHOLD
    bald_gt = torch.from_numpy(d.baldness > 0.5)
    on = scalp > 0
    inter = (bald_pred & bald_gt & on).flatten(1).sum(1).float()
    union = ((bald_pred | bald_gt) & on).flatten(1).sum(1).float()
    iou = torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))
    mess_pred = np.mean([messiness(pred[i][present[i]].numpy()) for i in range(g)])
    mess_gt = np.mean([messiness(gt[i][present[i]].numpy()) for i in range(g)])
    return {
        "pos_err_mm": per_groom(pos),
        "loc_err_mm": per_groom(loc),
        "baldness_iou": float(iou.mean()),
        "messiness_rel_mm": float((mess_pred - mess_gt) * 1000),
    }


def train_hairstyle_vae(
    data_dir: str | Path,
    out_dir: str | Path,
    strand_vae_weights: str | Path,
    cfg: HairstyleVAEConfig | None = None,
    loop: LoopConfig | None = None,
    batch: int = 32,
    resume: bool = False,
) -> tuple[HairstyleVAE, dict]:
    cfg, loop = cfg or HairstyleVAEConfig(), loop or LoopConfig()
    manifest = read_manifest(data_dir)
    rank, world = distributed()
    torch.manual_seed(loop.seed)
    strand_vae = load_strand_vae(strand_vae_weights)
    train = map_data(data_dir, "train", strand_vae, mirror=True)
    test = map_data(data_dir, "test", strand_vae, mirror=False)
    scalp = scalp_mask()
    model = HairstyleVAE(cfg)
    hair = (train.maps.abs().sum(1) > 0).flatten()
    model.set_normalisation(train.maps.permute(0, 2, 3, 1).reshape(-1, cfg.strand_latent)[hair])
    schedule = BatchSchedule(len(train.maps), batch, loop.seed, rank, world)
    gen = torch.Generator()

    def step(m, i: int) -> dict[str, torch.Tensor]:
        # the noise is a function of the step, so a resumed run is exact
        gen.manual_seed(step_seed(loop.seed, i, rank))
        idx = torch.from_numpy(schedule(i))
        lm, bald = train.maps[idx], train.baldness[idx]
        m_hat, b_hat, mu, logvar = m(lm, bald, scalp, generator=gen)
        return hairstyle_vae_loss(cfg, model, m_hat, b_hat, lm, bald, scalp, mu, logvar)

    def evaluate(m) -> dict[str, float]:
        r = evaluate_hairstyle_vae(model, strand_vae, test)
        return {"val": r["pos_err_mm"], **r}

    config = {"model": asdict(cfg), "loop": asdict(loop), "batch": batch, "data": manifest,
              "strand_vae": str(strand_vae_weights)}  # fmt: skip
    state = run_loop(model, step, evaluate, Path(out_dir), loop, "hairstyle-vae", config, resume,
                     plot_keys=("total", "latent_map", "baldness", "val"))  # fmt: skip
    load_best(model, Path(out_dir))
    fit_code_distribution(model, train)
    return model, state


@torch.no_grad()
def fit_code_distribution(model: HairstyleVAE, train: MapData, batch: int = 256) -> None:
    """Store the mean/std of the training grooms' codes for sampling."""
    model.eval()
    scalp = scalp_mask()
    mus = [model.encode(train.maps[s : s + batch], train.baldness[s : s + batch], scalp)[0]
           for s in range(0, len(train.maps), batch)]  # fmt: skip
    model.set_code_distribution(torch.cat(mus))
