"""Densification: speed of every stage, and penetration of nearest vs bilinear vs neural.

    python benchmarks/bench_densify.py [--seeds 2] [--categories a,b] [--no-gt]
                                       [--out benchmarks/DENSIFY.md]

1. Timing: ~320 guides -> ~25K dense strands (upsampling) -> ~150K strands
   (noise, wisps, x6 duplication, penetration correction) with the default
   :class:`prior.refine.RefineConfig`, for a synthetic guide groom and a
   prior sample, at torch's default thread count and at one thread.
2. Penetration (the paper's Table 4): held-out synthetic guide grooms
   (``prior.synth.generate(category, seed, roots="guide")`` at the test
   seeds after the upsampler's validation seeds) upsampled by nearest and bilinear, in
   the scalp frame with and without the clearance lift (``keep_clearance``, the
   default) and in the global frame, and by the shipped neural upsampler (when
   ``prior/weights/upsampler.safetensors`` is there), before any penetration correction; per
   mille of vertices and of strands inside the head SDF. With the ground
   truth (the same recipe grown on the dense texels) also the mean vertex
   distance to the true dense strand at the same texel (mm).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from prior.densify import upsample
from prior.head import template_head
from prior.refine import RefineConfig, penetration_permille, refine
from prior.synth import RECIPES, generate
from prior.synth.dataset import split_seeds
from prior.upsampler import VALIDATION_SEEDS, WEIGHTS_FILE
from prior.weights import WEIGHTS_DIR

NEURAL = (WEIGHTS_DIR / WEIGHTS_FILE).is_file()
VARIANTS = (  # (method, frame, keep_clearance); the first two and neural are the defaults
    ("nearest", "scalp", True),
    ("bilinear", "scalp", True),
    ("nearest", "scalp", False),
    ("bilinear", "scalp", False),
    ("nearest", "global", False),
    ("bilinear", "global", False),
) + ((("neural", "scalp", True),) if NEURAL else ())
SHORT = {"nearest": "NN", "bilinear": "BL", "neural": "neural"}


def variant_key(method: str, frame: str, lift: bool) -> str:
    return f"{method}_{frame}" + ("" if lift else "_nolift")


def label(method: str, frame: str, lift: bool) -> str:
    return f"{SHORT[method]} {frame}" + (" lift" if lift else "")


def time_pipeline(name: str, guides, present, head, threads: int, method: str = "bilinear") -> dict:
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        t0 = time.perf_counter()
        dense = upsample(guides, present, head=head, method=method)
        row = {"groom": name, "method": method, "threads": threads,
               "upsample": time.perf_counter() - t0}  # fmt: skip
        out, report = refine(dense, RefineConfig(), head)
        row.update(report["seconds"])
        row["total"] = time.perf_counter() - t0
        row.update(guides=int(present.sum()) if present is not None else len(guides),
                   dense=len(dense), strands=len(out),
                   before=report["penetration_permille_before"],
                   after=report["penetration_permille_after"],
                   removed=report["removed_penetrating"])  # fmt: skip
    finally:
        torch.set_num_threads(old)
    return row


def texel_error_mm(pred, truth) -> float:
    """Mean vertex distance (mm) between strands at the same dense texel."""
    key = lambda uv: np.round(uv.numpy() * 4096).astype(np.int64) @ np.array([1, 8192])  # noqa: E731
    kp, kt = key(pred.root_uv), key(truth.root_uv)
    common, ip, it = np.intersect1d(kp, kt, return_indices=True)
    if len(common) == 0:
        return float("nan")
    d = (pred.points[torch.from_numpy(ip)] - truth.points[torch.from_numpy(it)]).norm(dim=-1)
    return float(d.mean()) * 1000.0


def main(categories: list[str], seeds: int, gt: bool, out: Path | None) -> dict:
    head = template_head()
    for m in ("bilinear", "neural") if NEURAL else ("bilinear",):  # warm up (caches, weights)
        upsample(generate("buzz", 0).strands, head=head, method=m)

    # 1. timing
    timing = []
    synth = generate("long_wavy", split_seeds("bench", 1)[0], roots="guide", head=head)
    grooms = [("synthetic long_wavy", synth.strands, None)]
    try:
        from prior.model import GroomPrior

        prior = GroomPrior.load()
        with torch.no_grad():
            g = prior.decode(prior.sample(3))
        grooms.append(("prior sample seed 3", g.strands[0], g.present[0]))
    except Exception as e:  # no shipped weights: time the synthetic groom only
        print(f"prior sample skipped: {e}")
    runs = [(t, "bilinear") for t in sorted({torch.get_num_threads(), 1}, reverse=True)]
    runs += [(t, "neural") for t, _ in runs] if NEURAL else []
    for threads, method in runs:
        for name, guides, present in grooms:
            row = time_pipeline(name, guides, present, head, threads, method)
            timing.append(row)
            print(f"{name:22s} {method} threads {threads}: total {row['total']:5.1f} s "
                  f"({row['strands']} strands; upsample {row['upsample']:.1f}, "
                  f"noise {row['noise']:.1f}, wisps {row['wisps']:.1f}, "
                  f"duplicate {row['duplicate']:.1f}, penetration {row['penetration']:.1f})",
                  flush=True)  # fmt: skip

    # 2. penetration, nearest vs bilinear
    rows = []
    for name in categories:
        for seed in split_seeds("test", VALIDATION_SEEDS + seeds)[VALIDATION_SEEDS:]:
            g = generate(name, seed, roots="guide", head=head)
            truth = generate(name, seed, roots="dense", head=head).strands if gt else None
            row = {"category": name, "seed": seed}
            if truth is not None:
                row["gt_vertex"] = penetration_permille(truth, head)
                row["gt_strand"] = penetration_permille(truth, head, per="strand")
            for method, frame, lift in VARIANTS:
                dense = upsample(g.strands, method=method, frame=frame, keep_clearance=lift,
                                 head=head)  # fmt: skip
                k = variant_key(method, frame, lift)
                row[f"{k}_vertex"] = penetration_permille(dense, head)
                row[f"{k}_strand"] = penetration_permille(dense, head, per="strand")
                if truth is not None:
                    row[f"{k}_err_mm"] = texel_error_mm(dense, truth)
            rows.append(row)
            print(f"{name:18s} {seed}: " + "  ".join(
                f"{label(*v)} {row[variant_key(*v) + '_vertex']:.2f}/{row[variant_key(*v) + '_strand']:.1f}"
                for v in VARIANTS), flush=True)  # fmt: skip
    if out:
        out.write_text(report_markdown(timing, rows, gt, seeds))
    return {"timing": timing, "penetration": rows}


def report_markdown(timing: list[dict], rows: list[dict], gt: bool, seeds: int) -> str:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cfg = RefineConfig()
    lines = [
        "# Densification",
        "",
        f"`python benchmarks/bench_densify.py` on {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores (load average {load:.1f} at the end: the cores are shared).",
        "",
        "## Speed: ~320 guides -> ~150K strands",
        "",
        f"Default refinement: noise {cfg.noise}, {cfg.wisps} wisps with stickiness "
        f"{cfg.stickiness}, x{cfg.duplicates} duplicates (variation {cfg.duplicate_noise}), "
        "penetration correction (k = 20, delta = 0.9) and removal. Goal: whole densify < 60 s. "
        "Seconds per stage (writing the file is not included: 0.4-3 s for 150K strands, "
        "by format).",
        "",
        "| groom | upsampling | torch threads | guides | dense | strands | upsample | noise | "
        "wisps | duplicate | penetration | total | pen. before (‰ vert.) | removed |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in timing:
        lines.append(
            f"| {r['groom']} | {r['method']} | {r['threads']} | {r['guides']} | {r['dense']} | "
            f"{r['strands']} | "
            f"{r['upsample']:.1f} | {r['noise']:.1f} | {r['wisps']:.1f} | {r['duplicate']:.1f} | "
            f"{r['penetration']:.1f} | **{r['total']:.1f}** | {r['before']:.2f} | {r['removed']} |"
        )
    lines += [
        "",
        "## Penetration after upsampling (paper Table 4: NN 0.0 ‰, BL 5.0 ‰, ours 1.5 ‰ of hairs)",
        "",
        f"Held-out synthetic guide grooms: every category at {seeds} test seed(s) "
        f"(`split_seeds('test', {VALIDATION_SEEDS + seeds})[{VALIDATION_SEEDS}:]`: the first "
        "test seed is where the upsampler's training picked its checkpoint), upsampled to "
        "216 x 288, no penetration correction. "
        "Per mille of vertices 1..99 (roots excluded) / of strands with a vertex inside the "
        "head SDF. *scalp*: guides transported along the scalp normals; *global*: plain "
        "root-relative displacements; *lift*: each transported copy lifted to its guide's "
        "height above the scalp (up to 5 mm). *scalp lift* is the default. NN = nearest, "
        "BL = bilinear."
        + (
            " *err*: mean vertex distance to the ground-truth dense strand at the same texel "
            "(the recipe grown on the dense texels)."
            if gt
            else ""
        ),  # fmt: skip
        "",
    ]
    keys = [variant_key(*v) for v in VARIANTS]
    head_cols = ["category"] + [f"{label(*v)} ‰ v / s" for v in VARIANTS]
    if gt:
        head_cols += ["truth ‰ v / s"] + [f"{label(*v)} err mm" for v in VARIANTS]
    lines.append("| " + " | ".join(head_cols) + " |")
    lines.append("|" + "---|" * len(head_cols))
    by_cat: dict[str, list[dict]] = {}
    for r in rows:
        by_cat.setdefault(r["category"], []).append(r)

    def mean(rs, key):
        return float(np.mean([r[key] for r in rs]))

    for cat, rs in [*by_cat.items(), ("**mean**", rows)]:
        cells = [cat] + [f"{mean(rs, k + '_vertex'):.2f} / {mean(rs, k + '_strand'):.1f}"
                         for k in keys]  # fmt: skip
        if gt:
            cells.append(f"{mean(rs, 'gt_vertex'):.2f} / {mean(rs, 'gt_strand'):.1f}")
            cells += [f"{mean(rs, k + '_err_mm'):.1f}" for k in keys]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", NOTES]
    return "\n".join(lines) + "\n"


NOTES = """## Notes

* The penetration correction only traverses strands with a vertex inside
  the head, so its cost follows how much of the groom penetrates: the prior
  sample at seed 3 decodes short guides lying into the scalp (a third of its
  vertices inside before correction), the synthetic groom very few.
* Torch threads: the traversal runs on one thread by itself (its thousands of
  small tensor ops gain nothing from a second one); the other stages use the
  default. On these shared cores a second torch thread often *costs* time
  (a busy core makes every parallel op wait), hence both rows.
* Without the lift, nearest copies guides whole and only penetrates where a
  copy moved to a root up to half a guide texel (0.5-1.5 cm) away cuts into
  the head -- almost nowhere except in the gathered styles (ponytail, bun),
  whose guides hug the head for 20 cm: the head is not a sphere, so no
  rotation about the root keeps a long copy on it. The lift (the default)
  raises each transported copy, point by point along the SDF gradient, to
  its guide's own height above the scalp there (capped at 5 mm), so a copy
  of a guide that is outside the head is outside too: nearest goes to 0, as
  in the paper. Bilinear still blends guides from the two sides of a parting
  line or a layered cut into strands that dip into the scalp (bob, lob,
  centre part, curtain bangs, shag, wolf cut): the paper's BL effect, of the
  same size per strand. The lift costs about 0.6 s of upsampling and leaves
  the distance to the ground truth as it was.
* Frames: transporting the guides along the scalp normals (*scalp*, the
  default) helps most where copies are moved around a curved head (nearest
  on ponytail/bun, bilinear across partings) and costs a little where
  strands lie along the scalp far from the root (slicked back, receding,
  fringe), where the rotation about the root is too much; on average it is
  the better of the two, and the distance to the ground truth is the same.
  (A rotation about the head centre and a rotation faded out along the
  strand were tried too: neither was better on average.)
* The per mille of strands is the paper's hair count; vertices are what
  the penetration correction works on. The ground-truth dense grooms have
  (almost) none.
* Neural (the shipped `prior/weights/upsampler.safetensors`, scalp frame
  with the lift, trained on crops with the same lift): its weights stay
  close to bilinear except along parting lines and layered cuts, where it
  leans towards one side. It roughly halves bilinear's penetration on the
  parted styles (bob, lob, centre part, curtain bangs, shag) and is about as
  close to the ground truth. Its upsampling costs about 0.5 s more than
  bilinear on 2 cores (the 12 convolutions over the 216 x 288 map).
"""


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--categories", default=",".join(RECIPES))
    ap.add_argument("--seeds", type=int, default=2, help="test seeds per category (default 2)")
    ap.add_argument("--no-gt", action="store_true", help="skip the ground-truth dense grooms")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "DENSIFY.md")
    a = ap.parse_args()
    main(a.categories.split(","), a.seeds, not a.no_gt, a.out)
