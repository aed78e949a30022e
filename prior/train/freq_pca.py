"""Fitting the ``freq-pca`` prior (``groomfit train freq-pca``): PCA of the
training strands' frequency codes and of the training guide maps."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file

from prior import freq_code as fc
from prior.freq_pca import FreqPCAPrior
from prior.latent_maps import mirror_split
from prior.strand_vae import code_to_cartesian
from prior.synth.dataset import load_split, read_manifest
from prior.train.export import write_run_weights
from prior.train.loop import sha256

__all__ = ["fit_freq_pca", "save_freq_pca", "train_freq_pca"]


def _pca(x: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mean ``(F,)``, basis ``(k, F)`` (orthonormal rows) and stds ``(k,)`` of rows ``x (N, F)``."""
    x = x.double()
    mean = x.mean(0)
    _, s, vh = torch.linalg.svd(x - mean, full_matrices=False)
    k = min(k, len(s))
    return mean.float(), vh[:k].float(), (s[:k] / max(len(x) - 1, 1) ** 0.5).float()


def fit_freq_pca(
    split, components: int = 64, hairstyle_components: int = 64, max_strands: int = 200_000,
    seed: int = 0,
) -> dict[str, torch.Tensor]:  # fmt: skip
    """PCA tensors from a training split (:class:`prior.synth.dataset.SplitData`):
    the strand basis from up to ``max_strands`` present strands, the map basis
    from every groom and its mirror."""
    rel = torch.from_numpy(np.ascontiguousarray(split.strands - split.strands[:, :, :1]))
    present = torch.from_numpy(split.present)
    flat = rel[present]
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(flat), min(max_strands, len(flat)), replace=False))
    x = code_to_cartesian(fc.encode(flat[torch.from_numpy(pick)]))
    s_mean, s_basis, s_std = _pca(x, components)
    tensors = {"strand_mean": s_mean, "strand_basis": s_basis, "strand_std": s_std.clamp_min(1e-9)}
    rows = []
    for d in (split, mirror_split(split)):
        r = torch.from_numpy(np.ascontiguousarray(d.strands - d.strands[:, :, :1]))
        p = torch.from_numpy(d.present)
        x = code_to_cartesian(fc.encode(r)) - s_mean
        z = (x @ s_basis.T) / tensors["strand_std"]
        z = z * p[..., None]
        rows.append(torch.cat([z, (~p).float()[..., None]], -1).flatten(1))
    m_mean, m_basis, m_std = _pca(torch.cat(rows), hairstyle_components)
    tensors |= {"map_mean": m_mean, "map_basis": m_basis, "map_std": m_std.clamp_min(1e-9)}
    return tensors


def save_freq_pca(path: str | Path, tensors: dict[str, torch.Tensor], meta: dict) -> str:
    """Write the tensors with groomfit metadata (``network: freq-pca``); returns the sha256."""
    save_file(
        {k: v.contiguous() for k, v in tensors.items()},
        str(path),
        metadata={"groomfit": json.dumps({"network": "freq-pca", **meta})},
    )
    return sha256(path)


@torch.no_grad()
def strand_metrics(prior: FreqPCAPrior, split, max_strands: int = 20000, seed: int = 0) -> dict:
    """Strand-level pos./loc. errors (mm, per groom then over grooms) of the PCA's
    projection of held-out strands."""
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
