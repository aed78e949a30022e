"""Does densification keep the guides' curls and waves? (`prior.densify`, "Detail")

    python benchmarks/densify_detail.py [--seeds 1] [--categories a b] [--no-real]
                                        [--max-points 100000] [--out benchmarks/DENSIFY_DETAIL.md]

The truth's own guides (each guide texel's nearest-rooted strand,
``benchmarks/hairstyle_real.py``'s ``guides_at_texels``) are densified to the 216 x 288
scalp map with whole strands blended (``detail_sigma`` 0) and with the
detail of the strongest neighbour kept (:data:`prior.densify.DETAIL_SIGMA`),
by bilinear and by the neural upsampler, no refinement; each is scored
against the truth as the reconstruction benchmark scores a groom
(:func:`recon.metrics.scores`: F1 at 3 mm / 30 deg, a seeded sample of at
most ``--max-points`` points per direction) and by the mean turning angle
between successive segments (degrees; the truth's is the target: a blend
that cancels curls turns less). Grooms: every recipe category at the
held-out ``bench`` seeds (the dense truth is the recipe grown on every dense
texel), and the real grooms of ``../shared/data/real-dev`` registered onto
the template head (the bench scenes ``harolongo`` and ``sintel``).
This measures densification alone: the guides are right, as no fit makes them.
"""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path

import numpy as np
import torch

from prior.densify import DETAIL_SIGMA, upsample
from prior.head import template_head
from prior.model import GroomPrior
from prior.strands import Curves
from prior.synth import RECIPES, generate
from prior.synth.dataset import split_seeds
from recon.metrics import scores

VARIANTS = (("bilinear", 0.0), ("bilinear", DETAIL_SIGMA), ("neural", 0.0),
            ("neural", DETAIL_SIGMA))  # fmt: skip


def turning_deg(strands: np.ndarray) -> float:
    """Mean angle (degrees) between successive segments of ``strands (N, L, 3)``."""
    t = np.diff(strands, axis=1)
    t /= np.linalg.norm(t, axis=-1, keepdims=True).clip(min=1e-12)
    return float(np.degrees(np.arccos(np.clip((t[:, 1:] * t[:, :-1]).sum(-1), -1, 1))).mean())


def score(dense: np.ndarray, truth: np.ndarray, max_points: int) -> float:
    pred = Curves(dense.reshape(-1, 3), np.full(len(dense), dense.shape[1]))
    return float(scores(pred, truth, max_points=max_points)["f1_3mm_30deg"])


def grooms(categories, seeds: int, real: bool, head):
    """``(name, truth (N, 100, 3))`` in the template frame."""
    for name in categories:
        for seed in split_seeds("bench", seeds)[:seeds]:
            yield f"{name} {seed}", generate(name, seed, roots="dense", head=head).strands.points
    if real:
        from recon import bench

        scenes = {s.name: s for s in bench.SCENES}
        for name in ("harolongo", "sintel"):
            if bench.real_dev_dir() is None:
                print("real grooms skipped: ../shared/data/real-dev not found")
                return
            from prior.strands import Strands

            yield name, Strands.from_curves(bench.scene_groom(scenes[name]), 100).points


def main(categories=None, seeds: int = 1, real: bool = True, max_points: int = 100_000,
         out: Path | None = None) -> list[dict]:  # fmt: skip
    from hairstyle_real import guides_at_texels  # this folder is on sys.path

    torch.manual_seed(0)
    head = template_head()
    prior = GroomPrior.load()
    rows = []
    for name, truth in grooms(categories or list(RECIPES), seeds, real, head):
        guides, present = guides_at_texels(prior, torch.as_tensor(truth, dtype=torch.float32))
        t = np.asarray(truth, dtype=np.float64)
        row = {"groom": name, "truth_turn": turning_deg(t)}
        for method, sigma in VARIANTS:
            dense = upsample(guides, present, method=method, detail_sigma=sigma, head=head)
            pts = dense.points.numpy()
            key = f"{method}_{sigma:g}"
            row[f"{key}_f1"] = score(pts, t, max_points)
            row[f"{key}_turn"] = turning_deg(pts)
        rows.append(row)
        print(f"{name:22s} " + "  ".join(
            f"{m} {s:g}: F1 {row[f'{m}_{s:g}_f1']:.3f} turn {row[f'{m}_{s:g}_turn']:.1f}"
            for m, s in VARIANTS) + f"  truth turn {row['truth_turn']:.1f}", flush=True)  # fmt: skip
    if out:
        out.write_text(report(rows, seeds, max_points))
    return rows


def report(rows: list[dict], seeds: int, max_points: int) -> str:
    cols = [(m, s) for m, s in VARIANTS]
    head = " | ".join(f"{m} {'detail' if s else 'whole'} F1" for m, s in cols)
    turn = " | ".join(f"{m} {'detail' if s else 'whole'} turn" for m, s in cols)
    lines = [
        "# Densification: keeping the guides' detail",
        "",
        f"`python benchmarks/densify_detail.py --seeds {seeds} --max-points {max_points}` on "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores. The truth's "
        "own guides densified to 216 x 288 without refinement, blending whole strands "
        f"(*whole*, `detail_sigma` 0) or keeping the strongest neighbour's detail (*detail*, "
        f"`detail_sigma` {DETAIL_SIGMA:g} m, the default of the reconstruction); F1 at 3 mm / "
        "30 deg against the truth, and the mean turning angle between successive segments "
        "(degrees; the truth's in the last column). See the script's docstring.",
        "",
        f"| groom | {head} | {turn} | truth turn |",
        "|---|" + "---:|" * (2 * len(cols) + 1),
    ]

    def line(name: str, r: dict) -> str:
        f1 = " | ".join(f"{r[f'{m}_{s:g}_f1']:.3f}" for m, s in cols)
        tn = " | ".join(f"{r[f'{m}_{s:g}_turn']:.1f}" for m, s in cols)
        return f"| {name} | {f1} | {tn} | {r['truth_turn']:.1f} |"

    for r in rows:
        lines.append(line(r["groom"], r))
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k != "groom"}
    lines.append(line("**mean**", mean))
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1, help="held-out seeds per category")
    ap.add_argument("--categories", nargs="+", help="recipe categories (default: all)")
    ap.add_argument("--no-real", action="store_true", help="skip the real grooms")
    ap.add_argument("--max-points", type=int, default=100_000,
                    help="points scored per direction (a seeded sample)")  # fmt: skip
    ap.add_argument("--out", type=Path, help="markdown table to write")
    a = ap.parse_args()
    main(a.categories, a.seeds, not a.no_real, a.max_points, a.out)
