"""Training the strand-VAE on the synthetic dataset (``groomfit train strand-vae``),
with strand-level augmentation (:mod:`prior.strand_augment`) and checkpoints
picked on a validation split carved from train."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from prior.eval_metrics import per_groom_mean, strand_errors_mm
from prior.strand_augment import AugmentConfig, augment_strands
from prior.strand_vae import StrandVAE, StrandVAEConfig, strand_vae_loss
from prior.synth.dataset import SplitData, load_split, read_manifest, selection_split
from prior.train.loop import BatchSchedule, LoopConfig, distributed, load_best, run_loop, step_seed


@dataclass
class StrandData:
    """Root-relative strands ``(N, 100, 3)`` float32 and their groom ids ``(N,)``."""

    strands: torch.Tensor
    groom: np.ndarray


def strand_data(source: str | Path | SplitData, split: str = "train") -> StrandData:
    """The present strands of a dataset split (or of loaded grooms), root-relative."""
    d = source if isinstance(source, SplitData) else load_split(source, split)
    rel = d.strands - d.strands[:, :, :1]
    groom = np.repeat(np.arange(len(d.strands)), d.present.sum(1))
    return StrandData(torch.from_numpy(np.ascontiguousarray(rel[d.present])), groom)


@torch.no_grad()
def evaluate_strand_vae(model: StrandVAE, data: StrandData, batch: int = 8192) -> dict[str, float]:
    """Paper Sec. 4.2 errors (mm, per groom then over grooms) of encode -> decode(mean)."""
    model.eval()
    pos, loc = [], []
    for s in range(0, len(data.strands), batch):
        gt = data.strands[s : s + batch]
        mu, _ = model.encode_strands(gt)
        pred = model.decode_strands(mu, torch.zeros(len(gt), 3))
        p, q = strand_errors_mm(pred, gt)
        pos.append(p)
        loc.append(q)
    pos, loc = torch.cat(pos).numpy(), torch.cat(loc).numpy()
    return {
        "pos_err_mm": per_groom_mean(pos, data.groom),
        "loc_err_mm": per_groom_mean(loc, data.groom),
    }


def train_strand_vae(
    data_dir: str | Path,
    out_dir: str | Path,
    cfg: StrandVAEConfig | None = None,
    loop: LoopConfig | None = None,
    batch: int = 2048,
    val_strands: int = 20000,
    resume: bool = False,
    augment: AugmentConfig | None = None,
    select_on: str = "validation",
) -> tuple[StrandVAE, dict]:
    """Train; returns the best model (by validation positional error, on
    un-augmented strands) and the run state. ``augment=None`` trains on the
    data as it is. ``select_on="test"`` trains on every training groom and
    picks the checkpoint on the test split, as the runs before the validation
    split did (to reproduce them)."""
    cfg, loop = cfg or StrandVAEConfig(), loop or LoopConfig()
    out_dir = Path(out_dir)
    manifest = read_manifest(data_dir)
    rank, world = distributed()
    torch.manual_seed(loop.seed)
    fit, held = selection_split(data_dir, select_on)
    train, valid = strand_data(fit), strand_data(held)
    rng = np.random.default_rng(loop.seed)
    pick = np.sort(
        rng.choice(len(valid.strands), min(val_strands, len(valid.strands)), replace=False)
    )
    val = StrandData(valid.strands[pick], valid.groom[pick])

    model = StrandVAE(cfg)
    sample = train.strands[
        torch.from_numpy(
            rng.choice(len(train.strands), min(100_000, len(train.strands)), replace=False)
        )
    ]
    model.set_normalisation(model.represent(sample))
    schedule = BatchSchedule(len(train.strands), batch, loop.seed, rank, world)
    gen = torch.Generator()

    def step(m, i: int) -> dict[str, torch.Tensor]:
        # the noise is a function of the step, so a resumed run is exact
        gen.manual_seed(step_seed(loop.seed, i, rank))
        strands = train.strands[torch.from_numpy(schedule(i))]
        if augment is not None and augment.active():
            strands = augment_strands(strands, augment, gen)
        code = model.represent(strands)
        code_hat, mu, logvar = m(code, generator=gen)  # through the DDP wrapper when there is one
        return strand_vae_loss(cfg, code_hat, code, mu, logvar, model)

    def evaluate(m) -> dict[str, float]:
        r = evaluate_strand_vae(m, val)
        return {"val": r["pos_err_mm"], **r}

    config = {"model": asdict(cfg), "loop": asdict(loop), "batch": batch, "data": manifest,
              "augment": asdict(augment) if augment is not None else None}  # fmt: skip
    state = run_loop(model, step, evaluate, out_dir, loop, "strand-vae", config, resume,
                     plot_keys=("total", "position_mm", "amplitude", "phase", "val"))  # fmt: skip
    load_best(model, out_dir)
    state["metrics_split"] = select_on
    return model, state
