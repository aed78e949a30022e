"""``groomfit eval prior``: held-out metrics of the shipped prior (paper Sec. 4.2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from prior.eval_metrics import per_groom_mean
from prior.model import GroomPrior
from prior.synth import RECIPES
from prior.synth.dataset import SplitData, load_split, split_seeds


def heldout_split(per_category: int = 10, data_dir: str | Path | None = None) -> SplitData:
    """The held-out test grooms: from a dataset folder, or regenerated from
    their seeds (deterministic, so the two are the same grooms)."""
    if data_dir is not None:
        return load_split(data_dir, "test")
    from prior.head import GUIDE_RES, template_head
    from prior.synth.dataset import groom_arrays, rebuild_strands

    scalp = template_head().scalp(GUIDE_RES)
    texels = np.argwhere(scalp.mask)
    roots = scalp.positions[scalp.mask]
    parts = []
    for c in RECIPES:
        for s in split_seeds("test", per_category):
            g = groom_arrays((c, s, 0))
            parts.append(
                (rebuild_strands(roots, g["displacements"]), g["present"], g["baldness"], c, s)
            )
    strands = np.stack([p[0] for p in parts])
    present = np.stack([p[1] for p in parts])
    strands[~present] = 0.0
    return SplitData(strands, present, np.stack([p[2] for p in parts]),
                     np.array([p[3] for p in parts]), np.array([p[4] for p in parts]), texels)  # fmt: skip


@torch.no_grad()
def strand_vae_metrics(prior: GroomPrior, strands: list[np.ndarray]) -> dict[str, float]:
    """Strand-VAE pos./loc. errors (mm) over grooms given as ``(N_i, 100, 3)`` arrays."""
    from prior import freq_code as fc
    from prior.eval_metrics import strand_errors_mm

    pos, loc, groom = [], [], []
    for i, s in enumerate(strands):
        gt = torch.from_numpy(np.ascontiguousarray(s - s[:, :1], dtype=np.float32))
        for b in range(0, len(gt), 16384):
            chunk = gt[b : b + 16384]
            mu, _ = prior.strand_vae.encode(fc.encode(chunk))
            p, q = strand_errors_mm(
                prior.strand_vae.decode_strands(mu, torch.zeros(len(chunk), 3)), chunk
            )
            pos.append(p.numpy())
            loc.append(q.numpy())
            groom.append(np.full(len(chunk), i))
    pos, loc, groom = np.concatenate(pos), np.concatenate(loc), np.concatenate(groom)
    return {
        "strand_vae_pos_err_mm": per_groom_mean(pos, groom),
        "strand_vae_loc_err_mm": per_groom_mean(loc, groom),
    }


@torch.no_grad()
def prior_metrics(prior: GroomPrior, split: SplitData) -> dict[str, float]:
    """Strand-VAE and hairstyle-VAE metrics on a held-out split."""
    from prior.train.hairstyle_vae import evaluate_hairstyle_vae, map_data_from_split

    out = strand_vae_metrics(
        prior, [split.strands[i][split.present[i]] for i in range(len(split.strands))]
    )
    hv = evaluate_hairstyle_vae(
        prior.hairstyle_vae, prior.strand_vae, map_data_from_split(split, prior.strand_vae)
    )
    out |= {f"hairstyle_vae_{k}" if k.endswith("err_mm") else k: v for k, v in hv.items()}
    out["grooms"] = int(len(split.strands))
    return out
