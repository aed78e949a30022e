"""Synthetic capture rendering speed: 16 views of 512² per groom.

    python benchmarks/bench_render.py [--out benchmarks/RENDER.md]

For held-out dense grooms of the benchmark scenes (~25K strands x 100
points): seconds to precompute the view-independent shading (shadow maps),
seconds for the 16 views, and the peak RSS of the process. Goal: < 30 s
for 16 views of a 25K-strand groom on 2 cores. Writing the PNGs and the
COLMAP model (``groomfit render``) adds about a second.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the groomfit CLI does (apps/cli.py)

import platform
import resource
import time
from pathlib import Path

import torch

from prior.head import template_head
from prior.synth import generate
from recon.bench import SCENES
from recon.camera import orbit_cameras
from recon.render import RenderConfig, make_scene, render_view

NAMES = ("bob", "long_wavy", "short_curly")


def main(out: Path | None) -> list[dict]:
    cfg = RenderConfig()
    head = template_head().mesh
    cams = orbit_cameras(
        cfg.views, cfg.size, target=cfg.target, distance=cfg.distance,
        elevations_deg=cfg.elevations_deg, fov_deg=cfg.fov_deg, seed=cfg.seed,
    )  # fmt: skip
    rows = []
    for name in NAMES:
        spec = next(s for s in SCENES if s.name == name)
        strands = generate(spec.category, spec.seed, roots="dense").strands.points
        t = time.perf_counter()
        scene = make_scene(strands, head, cfg)
        scene_s = time.perf_counter() - t
        t = time.perf_counter()
        for i, cam in enumerate(cams):
            render_view(scene, cam, i)
        views_s = time.perf_counter() - t
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        rows.append(
            dict(name=name, strands=len(strands), scene_s=scene_s, views_s=views_s, rss=rss)
        )
        print(f"{name:12s} {len(strands)} strands  shading {scene_s:.1f} s  "
              f"16 views {views_s:.1f} s  peak RSS {rss:.0f} MB", flush=True)  # fmt: skip
    if out:
        lines = [
            "# Synthetic capture rendering",
            "",
            f"`python benchmarks/bench_render.py` on {platform.machine()}, {os.cpu_count()} cores, "
            f"torch {torch.__version__} with {torch.get_num_threads()} threads; default "
            f"`RenderConfig` ({cfg.views} views, {cfg.size}², supersample {cfg.supersample}). "
            f"Load average when it ran: {os.getloadavg()[0]:.1f}. Goal: 16 views of a "
            "25K-strand groom < 30 s.",
            "",
            "| groom | strands | shading precompute (s) | 16 views (s) | total (s) | peak RSS (MB) |",
            "|---|---|---|---|---|---|",
        ]
        for r in rows:
            lines.append(f"| {r['name']} | {r['strands']} | {r['scene_s']:.1f} | "
                         f"{r['views_s']:.1f} | {r['scene_s'] + r['views_s']:.1f} | "
                         f"{r['rss']:.0f} |")  # fmt: skip
        out.write_text("\n".join(lines) + "\n")
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("RENDER.md"))
    main(ap.parse_args().out)
