"""Fitting the ``freq-pca`` prior (``groomfit train freq-pca``): PCA of the
training strands' frequency codes and of the training guide maps."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from prior.freq_pca import FreqPCAPrior, fit_freq_pca, save_freq_pca
from prior.synth.dataset import load_split, read_manifest
from prior.train.export import write_run_weights

__all__ = ["train_freq_pca"]


@torch.no_grad()
def strand_metrics(prior: FreqPCAPrior, split, max_strands: int = 20000, seed: int = 0) -> dict:
    """Strand-level pos./loc. errors (mm, per groom then over grooms) of the PCA's
    projection of held-out strands."""
    from prior import freq_code as fc
    from prior.eval_metrics import per_groom_mean, strand_errors_mm
    from prior.strand_vae import cartesian_to_code

    rel = split.strands - split.strands[:, :, :1]
    groom = np.repeat(np.arange(len(rel)), split.present.sum(1))
    flat = torch.from_numpy(np.ascontiguousarray(rel[split.present]))
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(flat), min(max_strands, len(flat)), replace=False))
    gt, groom = flat[torch.from_numpy(pick)], groom[pick]
    z = prior.encode_strands(gt)
    t = prior.t
    x = (z * t["strand_std"]) @ t["strand_basis"] + t["strand_mean"]
    pred = fc.decode(cartesian_to_code(x), torch.zeros(len(gt), 3))
    pos, loc = strand_errors_mm(pred, gt)
    return {
        "strand_pos_err_mm": per_groom_mean(pos.numpy(), groom),
        "strand_loc_err_mm": per_groom_mean(loc.numpy(), groom),
    }


def train_freq_pca(
    data_dir: str | Path,
    out_dir: str | Path,
    components: int = 64,
    hairstyle_components: int = 64,
    seed: int = 0,
    ship: bool = False,
) -> dict:
    """Fit on the ``train`` split, evaluate on ``test``; writes
    ``OUT/model.safetensors`` (+ ``model.json``) and with ``ship`` copies it to
    ``prior/weights/freq_pca.safetensors`` with a manifest entry. Returns the metadata."""
    from prior.evaluate import hairstyle_metrics

    start = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = read_manifest(data_dir)
    tensors = fit_freq_pca(
        load_split(data_dir, "train"), components, hairstyle_components, seed=seed
    )
    prior = FreqPCAPrior(tensors)
    test = load_split(data_dir, "test")
    metrics = strand_metrics(prior, test) | hairstyle_metrics(prior, test)
    meta = {
        "network": "freq-pca",
        "config": {
            "components": components,
            "hairstyle_components": hairstyle_components,
            "seed": seed,
        },  # fmt: skip
        "metrics": metrics,
        "data": {k: data[k] for k in ("format", "version", "categories", "splits")},
        "minutes": round((time.perf_counter() - start) / 60, 2),
    }
    return write_run_weights(out_dir, meta, lambda path, m: save_freq_pca(path, tensors, m), ship)
