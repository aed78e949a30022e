"""How much of the strand-VAE's error on a real groom is the file's sampling?

    python benchmarks/strand_sampling.py [--vertices 21] [--grooms ../shared/data/real-dev/digital-salon/harolongo.data]

harolongo.data stores each strand as a 21-vertex polyline, about five
vertices per wave. This stores held-out synthetic grooms the same way
(arc-length resampled to ``--vertices``, then read back to 100 points along
the straight segments, or along the Catmull-Rom spline through the vertices
as ``groomfit eval prior --smooth`` does) and prints the shipped strand-VAE's
positional / local errors (mm, per groom then over grooms, paper Sec. 4.2)
for each, next to the real grooms read both ways: a markdown table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

CATEGORIES = ("shoulder_wavy", "long_wavy", "lob")


def _errors(vae, strands: np.ndarray) -> tuple[float, float]:
    from prior.eval_metrics import strand_errors_mm

    gt = torch.from_numpy(np.ascontiguousarray(strands - strands[:, :1], dtype=np.float32))
    with torch.no_grad():
        mu, _ = vae.encode_strands(gt)
        pos, loc = strand_errors_mm(vae.decode_strands(mu, torch.zeros(len(gt), 3)), gt)
    return float(pos.mean()), float(loc.mean())


def stored_as(strands: np.ndarray, vertices: int, smooth: bool) -> np.ndarray:
    """``(N, 100, 3)`` strands through ``vertices``-vertex polylines and back to 100 points."""
    from prior.strands import catmull_rom_polylines, resample_polylines

    n = len(strands)
    coarse = resample_polylines(strands.reshape(-1, 3), np.full(n, strands.shape[1]), vertices)[0]
    pts, counts = coarse.reshape(-1, 3), np.full(n, vertices)
    if smooth:
        pts, counts, _ = catmull_rom_polylines(pts, counts)
    return resample_polylines(pts, counts, 100)[0]


def main(vertices: int = 21, grooms: list[Path] | None = None, seeds: int = 3) -> str:
    from prior.formats import read_curves
    from prior.head import GUIDE_RES, template_head
    from prior.model import GroomPrior
    from prior.strands import Strands
    from prior.synth.dataset import groom_arrays, rebuild_strands, split_seeds

    vae = GroomPrior.load().strand_vae
    scalp = template_head().scalp(GUIDE_RES)
    roots = scalp.positions[scalp.mask]
    header = (
        f"| strands | as stored (100 points) | {vertices} vertices | {vertices} vertices, smooth |"
    )
    lines = [header, "|---|---|---|---|"]
    for category in CATEGORIES:
        rows = []
        for seed in split_seeds("test", seeds):
            g = groom_arrays((category, seed, 0))
            s = rebuild_strands(roots, g["displacements"])[g["present"]].astype(np.float64)
            rows.append([*_errors(vae, s), *_errors(vae, stored_as(s, vertices, False)),
                         *_errors(vae, stored_as(s, vertices, True))])  # fmt: skip
        r = np.mean(rows, axis=0)
        lines.append(f"| {category} (synthetic, {seeds} held-out grooms) | {r[0]:.2f} / {r[1]:.3f} "
                     f"| {r[2]:.2f} / {r[3]:.3f} | {r[4]:.2f} / {r[5]:.3f} |")  # fmt: skip
    for path in grooms or []:
        curves = read_curves(path)
        plain = _errors(vae, Strands.from_curves(curves).points.numpy().astype(np.float64))
        smooth = _errors(
            vae, Strands.from_curves(curves, smooth=True).points.numpy().astype(np.float64)
        )
        counts = np.unique(curves.counts)
        lines.append(f"| {Path(path).name} (real, {counts.min()}-{counts.max()} vertices) | - "
                     f"| {plain[0]:.2f} / {plain[1]:.3f} | {smooth[0]:.2f} / {smooth[1]:.3f} |")  # fmt: skip
    table = "\n".join(lines) + "\n"
    print(table, end="")
    return table


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--vertices", type=int, default=21, help="vertices per stored strand")
    p.add_argument("--grooms", type=Path, nargs="*", help="real groom files, read both ways",
                   default=[Path(__file__).resolve().parents[1] / "../shared/data/real-dev/"
                            "digital-salon/harolongo.data"])  # fmt: skip
    p.add_argument("--seeds", type=int, default=3, help="held-out grooms per category")
    a = p.parse_args()
    torch.set_num_threads(1)
    main(a.vertices, a.grooms, a.seeds)
