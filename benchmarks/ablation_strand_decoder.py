"""Strand-VAE decoder ablation: the paper's modulated sine network vs an MLP.

    python benchmarks/ablation_strand_decoder.py --data data/synth [--steps 600]

Both decoders (6 layers, width 256, same encoder, same loss and data) are
trained for the same number of steps from the same seed on the dataset's
training split; the table reports the held-out positional and local errors
(paper Sec. 4.2, mm). Writes docs/ablation_strand_decoder.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from prior import freq_code as fc
from prior.strand_vae import StrandVAE, StrandVAEConfig, strand_vae_loss
from prior.train.strand_vae import StrandData, evaluate_strand_vae, strand_data

DOCS = Path(__file__).resolve().parents[1] / "docs"


def run(
    cfg: StrandVAEConfig, train: torch.Tensor, val: StrandData, steps: int, seed: int = 0
) -> dict:
    torch.manual_seed(seed)
    model = StrandVAE(cfg)
    model.set_normalisation(fc.encode(train[:50000]))
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    gen = torch.Generator().manual_seed(seed)
    t = time.perf_counter()
    for _ in range(steps):
        model.train()
        code = fc.encode(train[torch.randint(0, len(train), (2048,), generator=gen)])
        out, mu, logvar = model(code, generator=gen)
        loss = strand_vae_loss(cfg, out, code, mu, logvar, model)["total"]
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
    return evaluate_strand_vae(model, val) | {"seconds": time.perf_counter() - t}


def main(data: Path, steps: int) -> dict:
    train = strand_data(data, "train").strands
    test = strand_data(data, "test")
    pick = np.random.default_rng(0).choice(len(test.strands), 20000, replace=False)
    val = StrandData(test.strands[pick], test.groom[pick])
    results = {}
    for name, cfg in (
        ("mlp", StrandVAEConfig(decoder="mlp")),
        ("modulated-sine, omega 1", StrandVAEConfig(decoder="modulated-sine", omega=1.0)),
        ("modulated-sine, omega 30", StrandVAEConfig(decoder="modulated-sine", omega=30.0)),
    ):
        results[name] = run(cfg, train, val, steps)
        print(name, results[name], flush=True)
    out = {"steps": steps, "results": results}
    DOCS.mkdir(exist_ok=True)
    (DOCS / "ablation_strand_decoder.json").write_text(json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=600)
    a = ap.parse_args()
    main(a.data, a.steps)
