"""Which starting hairstyle does the reconstruction pick, and why?

    python benchmarks/hairstyle_candidates.py [--scenes harolongo ...] [--top 6] [--weights DIR]

For each benchmark scene (rendered into the groomfit cache as `groomfit bench`
does) this scores the candidates of the hairstyle stage exactly as
:func:`recon.fit.reconstruct` with the fast preset builds them (64 prior
samples, the mean code, the encoded procedural bank), plus the scene's own
ground-truth guides (each texel's nearest-rooted strand), and prints a
markdown table of the best ``--top`` under the fitting loss and under
:func:`recon.objective.candidate_score` (the ranking the fit uses), with their loss
terms (orientation sin², outside and coverage distances in pixels of a
512-pixel image) and median strand length. The views are weighted by their
losses (``--view-weights loss``), not by their masks' agreement with the hair
volume as the reconstruction weights them (this script carves no volume), so
where a candidate is far off in a few views its score here is lower than
the reconstruction's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch


def candidate_names(prior_bank_size: int, samples: int) -> list[str]:
    from prior.synth import RECIPES

    per = prior_bank_size // len(RECIPES)
    return (
        [f"sample {i}" for i in range(samples)]
        + ["mean"]
        + [f"bank {c}/{s}" for c in RECIPES for s in range(per)]
        + ["ground truth"]
    )


def score_scene(scene, prior, cfg, scene_root: Path, work: Path) -> list[dict]:
    from hairstyle_real import guides_at_texels  # this folder is on sys.path

    from prior.strands import Strands
    from recon import bench, stages
    from recon.capture import load_capture
    from recon.hairstyle_bank import hairstyle_bank
    from recon.objective import candidate_score

    capture = load_capture(bench.build_scene(scene, scene_root))
    views = stages.load_views(capture, cfg.run.max_image_size)
    orient = stages.orientations(views, work / "orient", reuse=True)
    align = stages.alignment(capture, work, cfg.run.seed, reuse=True)
    objective = stages.objective(views, orient, align, prior.head, cfg)
    bank = hairstyle_bank(prior)
    codes = stages.hairstyle_candidates(prior, cfg)
    names = candidate_names(len(bank), cfg.steps.candidates)
    truth = guides_at_texels(prior, Strands.from_curves(bench.scene_groom(scene), 100).points)
    rows = []
    with torch.no_grad():
        decoded = prior.decode_hairstyle(codes)
        pairs = list(zip(decoded.strands, decoded.present, strict=True)) + [truth]
        for name, (strands, present) in zip(names, pairs, strict=True):
            if not bool(present.any()):
                continue
            total, terms = objective(strands, present)
            seg = (strands[present][:, 1:] - strands[present][:, :-1]).norm(dim=-1)
            rows.append({
                "name": name, "loss": float(total),
                "score": candidate_score(objective, strands, present),
                "length_cm": float(seg.sum(-1).median() * 100),
                **{k: terms[k] for k in ("orientation", "outside", "coverage")},
            })  # fmt: skip
    return rows


def main(scenes: list[str], top: int = 6, weights: str | None = None) -> dict[str, list[dict]]:
    from prior.head import cache_dir
    from prior.model import GroomPrior
    from recon import bench
    from recon.config import preset_config

    torch.manual_seed(0)
    cfg = preset_config("fast")
    prior = GroomPrior.load(weights)
    known = {s.name: s for s in bench.SCENES}
    results = {}
    for name in scenes:
        if name not in known:
            raise SystemExit(f"unknown scene {name!r}; known: {', '.join(known)}")
        work = cache_dir() / "hairstyle-candidates" / name
        work.mkdir(parents=True, exist_ok=True)
        rows = score_scene(known[name], prior, cfg, cache_dir() / "bench-scenes", work)
        results[name] = rows
        print(f"\n{name} ({len(rows) - 1} candidates, prior {prior.fingerprint()})\n")
        print("| ranked by | # | candidate | loss | score | orientation | outside px | "
              "coverage px | length cm |")  # fmt: skip
        print("|---|---:|---|---:|---:|---:|---:|---:|---:|")
        cands = [r for r in rows if r["name"] != "ground truth"]
        truth = [r for r in rows if r["name"] == "ground truth"]
        for key in ("loss", "score"):
            order = sorted(cands, key=lambda r: r[key])[:top] + truth
            for rank, r in enumerate(order, 1):
                label = "-" if r["name"] == "ground truth" else rank
                print(f"| {key} | {label} | {r['name']} | {r['loss']:.3f} | {r['score']:.3f} | "
                      f"{r['orientation']:.3f} | {r['outside']:.2f} | {r['coverage']:.2f} | "
                      f"{r['length_cm']:.1f} |")  # fmt: skip
    return results


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["harolongo"], help="benchmark scenes")
    ap.add_argument("--top", type=int, default=6, help="candidates shown per ranking")
    ap.add_argument("--weights", help="a folder of prior weights (default: the shipped ones)")
    args = ap.parse_args()
    main(args.scenes, args.top, args.weights)
