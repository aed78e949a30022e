"""Synthetic groom generation: speed and penetration, per category.

    python benchmarks/bench_synth.py [--categories a,b] [--out benchmarks/SYNTH.md]

For each category: seconds for one guide-level groom (~320 strands) and one
dense groom (216 x 288 texels, ~25K strands x 100 points), and the share of
dense-groom vertices inside the head by trimesh's ray-cast inside test on
20,000 sampled vertices (independent of the SDF the generator collides with).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from prior.head import template_head
from prior.synth import RECIPES, generate


def main(categories: list[str], out: Path | None) -> list[dict]:
    head = template_head()
    generate("buzz", 0, head=head)  # warm up (imports, caches)
    rows = []
    for name in categories:
        t = time.perf_counter()
        generate(name, 0, roots="guide", head=head)
        guide_s = time.perf_counter() - t
        t = time.perf_counter()
        dense = generate(name, 0, roots="dense", head=head)
        dense_s = time.perf_counter() - t
        pts = dense.strands.points.numpy().reshape(-1, 3)
        sample = pts[np.random.default_rng(0).choice(len(pts), 20000, replace=False)]
        inside = float(head.mesh.contains(sample).mean())
        rows.append({"category": name, "guide_s": guide_s, "dense_s": dense_s,
                     "dense_strands": len(dense.strands), "inside_fraction": inside})  # fmt: skip
        print(f"{name:18s} guide {guide_s:5.2f} s  dense {dense_s:5.2f} s  "
              f"({len(dense.strands)} strands)  inside {inside * 100:.3f} %", flush=True)  # fmt: skip
    if out:
        lines = [
            "# Synthetic groom generation",
            "",
            f"`python benchmarks/bench_synth.py` on {platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} cores, torch threads {__import__('torch').get_num_threads()}.",
            "Seed 0 of each category. Goal: guide groom < 0.5 s, dense groom < 10 s.",
            "",
            "| category | guide (s) | dense (s) | dense strands | dense vertices inside head (%) |",
            "|---|---|---|---|---|",
        ]
        for r in rows:
            lines.append(f"| {r['category']} | {r['guide_s']:.2f} | {r['dense_s']:.2f} | "
                         f"{r['dense_strands']} | {r['inside_fraction'] * 100:.3f} |")  # fmt: skip
        g = np.array([r["guide_s"] for r in rows])
        d = np.array([r["dense_s"] for r in rows])
        lines += [
            "",
            f"Mean: guide {g.mean():.2f} s (max {g.max():.2f}), dense {d.mean():.2f} s (max {d.max():.2f}).",
        ]
        out.write_text("\n".join(lines) + "\n")
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--categories", default=",".join(RECIPES))
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "SYNTH.md")
    a = ap.parse_args()
    main(a.categories.split(","), a.out)
