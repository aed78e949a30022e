"""Averaging two curly strands in different spaces (paper Fig. 12 / Sec. 4.3).

    python benchmarks/ablation_freq_vs_spatial.py [--weights DIR] [--spatial-weights DIR]

Pairs of curly strands (long_curly and afro test grooms, different curl
phases) are averaged (a) in spatial coordinates, (b) in the spatial
strand-VAE's latent space (the ``spatial-vae`` prior, ``prior/weights/spatial``),
(c) in the frequency code (amplitudes and phase vectors averaged), (d) in the
strand-VAE's frequency latent space -- the five columns of paper Fig. 12. The table reports the curl radius of the averages relative to
the mean curl radius of their two sources (1.0 = curliness kept); the figure
shows one pair. Writes docs/freq_vs_spatial.png and docs/freq_vs_spatial.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import torch

from prior import freq_code as fc
from prior.groom_stats import curl_radii
from prior.synth import generate
from prior.weights import load_strand_vae

DOCS = Path(__file__).resolve().parents[1] / "docs"


def pairs(count: int = 200, seed: int = 0):
    """Pairs of root-relative curly strands from held-out grooms."""
    rng = np.random.default_rng(seed)
    out = []
    for cat in ("long_curly", "afro", "short_curly"):
        g = generate(cat, 1_000_000, roots=400).strands.points.numpy()
        g = g - g[:, :1]
        i = rng.choice(len(g), (count // 3, 2))
        out.append(np.stack([g[i[:, 0]], g[i[:, 1]]], 1))
    return np.concatenate(out)  # (P, 2, 100, 3)


def draw(strands: list[np.ndarray], titles: list[str], size: int = 260) -> np.ndarray:
    """Side-by-side front projections (x right, y up) of root-relative strands."""
    extent = max(float(np.abs(np.concatenate(strands)[..., :2]).max()), 0.01)
    scale = (size - 40) / (2 * extent)
    panels = []
    for s, t in zip(strands, titles, strict=True):
        img = np.full((size, size, 3), 255, np.uint8)
        for k, strand in enumerate(s):
            px = size / 2 + strand[:, 0] * scale
            py = size / 2 - strand[:, 1] * scale
            pts = np.stack([px, py], 1).astype(np.int32)
            colour = [(200, 60, 40), (40, 120, 200)][k % 2] if len(s) > 1 else (20, 20, 20)
            cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        cv2.putText(img, t, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        panels.append(img)
    return np.concatenate(panels, 1)


def main(weights: Path | None, spatial_weights: Path | None = None) -> dict:
    from prior.weights import WEIGHTS_DIR

    vae = load_strand_vae(weights / "strand_vae.safetensors" if weights else None)
    spatial_vae = load_strand_vae(
        (spatial_weights or WEIGHTS_DIR / "spatial") / "strand_vae.safetensors"
    )
    p = torch.from_numpy(pairs()).float()  # (P, 2, 100, 3)
    zero = torch.zeros(len(p), 3)
    spatial = p.mean(1)
    code = fc.encode(p)
    freq = fc.decode(code.mean(1), zero)
    with torch.no_grad():
        mu, _ = vae.encode(code)
        latent = vae.decode_strands(mu.mean(1), zero)
        mu_s, _ = spatial_vae.encode_strands(p)
        spatial_latent = spatial_vae.decode_strands(mu_s.mean(1), zero)
    src = curl_radii(p.reshape(-1, 100, 3).numpy()).reshape(-1, 2).mean(1)
    result = {}
    for name, s in (("spatial", spatial), ("spatial_latent", spatial_latent),
                    ("frequency_code", freq), ("frequency_latent", latent)):  # fmt: skip
        r = curl_radii(s.numpy())
        result[name] = {"curl_radius_ratio_median": float(np.median(r / np.maximum(src, 1e-6))),
                        "curl_radius_mm_median": float(np.median(r) * 1000)}  # fmt: skip
    result["sources_curl_radius_mm_median"] = float(np.median(src) * 1000)
    result["pairs"] = int(len(p))
    i = int(np.argmax(src > np.median(src)))
    img = draw(
        [
            p[i].numpy(),
            spatial[i : i + 1].numpy(),
            spatial_latent[i : i + 1].numpy(),
            freq[i : i + 1].numpy(),
            latent[i : i + 1].numpy(),
        ],
        [
            "two curly strands",
            "spatial average",
            "spatial-latent average",
            "frequency-code average",
            "frequency-latent average",
        ],
    )
    DOCS.mkdir(exist_ok=True)
    cv2.imwrite(str(DOCS / "freq_vs_spatial.png"), img)
    (DOCS / "freq_vs_spatial.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None, help="frequency strand-VAE folder")
    ap.add_argument("--spatial-weights", type=Path, default=None, help="spatial strand-VAE folder")
    args = ap.parse_args()
    main(args.weights, args.spatial_weights)
