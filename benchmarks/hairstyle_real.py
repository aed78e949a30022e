"""Do real grooms have a hairstyle code? Encode each groom through the shipped
hairstyle-VAE and decode it again.

    python benchmarks/hairstyle_real.py [--synthetic 5] [--weights DIR] [--refine 200]

The real-dev grooms (harolongo, sintel) are brought onto the template head as
the benchmark scenes are (:func:`recon.bench.register_real_groom`); every
guide texel takes the strand whose root is nearest (present when within 1 cm).
Procedural grooms of some recipes, drawn at full density from a seed outside
the training split, are sampled the same way as a reference. For each groom
it prints a markdown row: the guides present in and out (of the 320
texels; a real groom covers only part of the template scalp), the largest strand latent (in the hairstyle-VAE's
input normalisation, per dimension), the code's norm in the prior's standard units (the
training codes have about sqrt(512) = 22.6), the median strand length in and
out (cm), and the positional guide error (mm, mean over the guides present in
both; `groomfit eval prior` reports the same error on held-out synthetic
grooms); then the error over every guide in (`GroomPrior.guide_error_mm`) of
the encoder's code and of that code refined towards the guides
(`GroomPrior.encode(..., refine=--refine)`, as `groomfit interpolate` does),
and the refined code's norm.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

SYNTHETIC = ("shoulder_wavy", "lob", "long_wavy", "bob", "ponytail")


def guides_at_texels(prior, strands: torch.Tensor, within: float = 0.01):
    """Dense strands ``(N, 100, 3)`` (template frame, metres) -> the prior's guides
    ``(T, 100, 3)`` (each texel's nearest strand, moved onto the texel's root)
    and ``present (T,)``."""
    from scipy.spatial import cKDTree

    roots = strands[:, 0]
    d, i = cKDTree(roots.numpy()).query(prior.roots.cpu().numpy())
    guides = strands[i] - roots[i][:, None] + prior.roots.cpu()[:, None]
    return guides, torch.from_numpy(d < within)


@torch.no_grad()
def round_trip(prior, strands: torch.Tensor, refine: int = 200) -> dict:
    guides, present = guides_at_texels(prior, strands)
    u = prior.encode_guides(guides[None], present[None])
    h = prior.encode(guides[None], present[None], refine=refine)
    g = prior.decode_hairstyle(u)
    out, kept = g.strands[0], g.present[0]

    def length_cm(s):
        return float((s[:, 1:] - s[:, :-1]).norm(dim=-1).sum(-1).median() * 100)

    hv = prior.hairstyle_vae
    z = prior.strand_vae.encode_strands((guides - guides[:, :1])[present])[0]
    z_max = float(((z - hv.map_mean) / hv.map_std).abs().max())
    both = present & kept
    err = float((out[both] - guides[both]).norm(dim=-1).mean() * 1000) if both.any() else np.nan
    return {
        "u_norm": float(u.norm()),
        "z_max": z_max,
        "length_in_cm": length_cm(guides[present]),
        "length_out_cm": length_cm(out[kept]) if kept.any() else 0.0,
        "pos_err_mm": err,
        "encoded_err_mm": float(
            prior.guide_error_mm(
                prior.encode(guides[None], present[None]), guides[None], present[None]
            )[0]
        ),
        "refined_err_mm": float(prior.guide_error_mm(h, guides[None], present[None])[0]),
        "refined_u_norm": float(((h - hv.code_mean) / hv.code_std).norm()),
        "present_in": int(present.sum()),
        "present_out": int(kept.sum()),
    }


def main(synthetic_seed: int = 5, weights: str | None = None,
         refine: int = 200) -> list[tuple[str, dict]]:  # fmt: skip
    from prior.model import GroomPrior
    from prior.strands import Strands
    from prior.synth import generate
    from recon import bench

    torch.manual_seed(0)
    prior = GroomPrior.load(weights)
    rows = []
    seen = set()
    for scene in bench.SCENES:
        if scene.groom_file is None or scene.groom_file in seen:
            continue  # the own-head scenes bring the same groom onto the template head
        seen.add(scene.groom_file)
        groom = bench.scene_groom(scene)  # on the template head
        rows.append((scene.name, round_trip(prior, Strands.from_curves(groom, 100).points, refine)))
    for category in SYNTHETIC:
        strands = generate(category, synthetic_seed, roots="dense").strands.points
        rows.append((f"{category} (seed {synthetic_seed})", round_trip(prior, strands, refine)))
    print("| groom | guides in / out | largest strand latent | code norm | length in (cm) "
          "| length out (cm) | guide pos. err (mm) | every guide in: encoded / refined (mm) "
          "| refined code norm |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, r in rows:
        print(f"| {name} | {r['present_in']} / {r['present_out']} | {r['z_max']:.1f} | "
              f"{r['u_norm']:.1f} | {r['length_in_cm']:.1f} | {r['length_out_cm']:.1f} | "
              f"{r['pos_err_mm']:.1f} | {r['encoded_err_mm']:.1f} / {r['refined_err_mm']:.1f} | "
              f"{r['refined_u_norm']:.1f} |")  # fmt: skip
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--synthetic", type=int, default=5, help="seed of the procedural grooms")
    ap.add_argument("--weights", help="a folder of prior weights (default: the shipped ones)")
    ap.add_argument("--refine", type=int, default=200, help="steps of the refined encoding")
    args = ap.parse_args()
    main(args.synthetic, args.weights, args.refine)
