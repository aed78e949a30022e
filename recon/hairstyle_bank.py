"""The hairstyle bank: the procedural training grooms as hairstyle codes.

Stage 2 of the fit tries these codes beside the prior's samples as the start
of the hairstyle search; they are encoded once per prior and cached.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch

from prior.formats.common import atomic_output

__all__ = ["hairstyle_bank"]


def hairstyle_bank(prior, seeds_per_category: int = 2, progress: bool = False) -> torch.Tensor:
    """``(R * seeds, H)`` hairstyle codes (the prior's standard units) of the
    procedural training grooms (every recipe, training seeds ``0 ..
    seeds_per_category - 1``), encoded by ``prior.encode_guides``; cached in the
    groomfit cache folder, keyed by ``prior.fingerprint()``."""
    from prior.head import cache_dir
    from prior.synth import RECIPES, generate

    key = hashlib.sha256(prior.fingerprint().encode()).hexdigest()[:12]
    path = cache_dir() / f"hairstyle_bank_{prior.name}_{seeds_per_category}_{key}.npy"
    if path.exists():
        try:
            return torch.from_numpy(np.load(path))
        except (OSError, ValueError):
            pass  # a damaged cache is rebuilt
    lookup = {(int(r), int(c)): i for i, (r, c) in enumerate(prior.texels.cpu().numpy())}
    codes = []
    from tqdm import tqdm

    jobs = [(c, s) for c in RECIPES for s in range(seeds_per_category)]
    for category, seed in tqdm(jobs, desc="prior bank", unit="groom", disable=not progress):
        g = generate(category, seed, roots="guide")
        strands = prior.roots.cpu()[:, None, :].repeat(1, 100, 1).clone()
        present = torch.zeros(len(prior.texels), dtype=torch.bool)
        idx = torch.tensor([lookup[(int(r), int(c))] for r, c in g.texels])
        strands[idx] = g.strands.points
        present[idx] = True
        with torch.no_grad():
            dev = prior.roots.device
            codes.append(prior.encode_guides(strands[None].to(dev), present[None].to(dev)).cpu())
    bank = torch.cat(codes).float()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        np.save(f, bank.numpy())
    return bank
