"""Grow a synthetic groom and export it for Blender (USD) and Unreal (Alembic).

    python examples/export_synthetic_groom.py --category long_curly --seed 2 -o out/

Writes ``<category>.usdc`` (metres) and, when the Alembic extra is
installed, ``<category>.abc`` (centimetres, Unreal's groom schema).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from prior.formats import alembic, write_curves
from prior.groom_stats import groom_summary
from prior.synth import generate


def main(category: str, seed: int, out_dir: Path, roots: str | int = "dense") -> dict:
    """Generate one groom and write it; returns its statistics and the written paths."""
    groom = generate(category, seed, roots=roots)
    curves = groom.strands.to_curves(guide=roots == "guide")
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / f"{category}.usdc"]
    write_curves(written[0], curves, units="m")
    if alembic.available():
        written.append(out_dir / f"{category}.abc")
        write_curves(written[1], curves, units="cm")
    stats = groom_summary(groom.strands.points.numpy())
    return {"strands": len(groom.strands), "files": [str(p) for p in written], **stats}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--category", default="long_wavy")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--roots", default="dense", help="guide | dense | N")
    ap.add_argument("-o", "--output", type=Path, default=Path("out"))
    a = ap.parse_args()
    roots = a.roots if a.roots in ("guide", "dense") else int(a.roots)
    for k, v in main(a.category, a.seed, a.output, roots).items():
        print(f"{k}: {v}")
