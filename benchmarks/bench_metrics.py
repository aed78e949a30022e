"""Reconstruction metrics: speed and memory of scoring a full-size groom.

    python benchmarks/bench_metrics.py [--category long_wavy] [--out benchmarks/METRICS.md]

The ground truth is one dense synthetic groom (216 x 288 texels, ~25K strands x
100 points). Each prediction is that groom duplicated 6 times (~150K strands,
the size of a densified reconstruction), every copy moved by a random offset
per strand plus a small jitter per point:

* ``close``: offsets of sigma 1 mm, jitter 0.2 mm (a good reconstruction);
* ``rough``: offsets of sigma 3 mm, jitter 0.5 mm (a poor one: many points
  need the K-nearest and ball queries beyond the nearest neighbour).

Every case is scored by :func:`recon.metrics.scores` (exact, all points) in a
fresh process, which reports its wall and CPU seconds and its peak RSS (the
loaded inputs included). Goal: < 30 s per case on 2 cores.

``--out`` replaces only the table this script writes: the file's later
sections (from its first ``## `` heading on, measurements made by hand with
the commands they name) are kept.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

CASES = {"close": (1.0e-3, 0.2e-3), "rough": (3.0e-3, 0.5e-3)}
"""name -> (per-strand offset sigma, per-point jitter sigma) in metres."""
COPIES = 6


def _score(pred_path: str, gt_path: str, queue) -> None:
    """Child process: load, score, report (seconds, cpu seconds, peak RSS MB, scores)."""
    from recon.metrics import scores

    pred, gt = np.load(pred_path), np.load(gt_path)
    t, c = time.perf_counter(), time.process_time()
    result = scores(pred, gt)
    seconds, cpu = time.perf_counter() - t, time.process_time() - c
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    queue.put((seconds, cpu, peak, result))


def _prediction(gt: np.ndarray, offset: float, jitter: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    copies = []
    for _ in range(COPIES):
        moved = gt + rng.normal(0.0, offset, size=(len(gt), 1, 3)).astype(np.float32)
        copies.append(moved + rng.normal(0.0, jitter, size=gt.shape).astype(np.float32))
    return np.concatenate(copies)


def main(category: str, out: Path | None) -> list[dict]:
    from prior.synth import generate

    t = time.perf_counter()
    gt = generate(category, 0, roots="dense").strands.points.numpy()
    print(f"ground truth: {category} seed 0, {len(gt)} strands ({time.perf_counter() - t:.1f} s)")
    rows = []
    ctx = mp.get_context("spawn")
    with tempfile.TemporaryDirectory() as tmp:
        gt_path = os.path.join(tmp, "gt.npy")
        np.save(gt_path, gt)
        for i, (name, (offset, jitter)) in enumerate(CASES.items()):
            pred_path = os.path.join(tmp, f"{name}.npy")
            pred = _prediction(gt, offset, jitter, seed=i)
            np.save(pred_path, pred)
            queue = ctx.Queue()
            load = os.getloadavg()[0]
            child = ctx.Process(target=_score, args=(pred_path, gt_path, queue))
            child.start()
            seconds, cpu, peak, result = queue.get()
            child.join()
            rows.append({"case": name, "pred_strands": len(pred), "gt_strands": len(gt),
                         "pred_points": pred.shape[0] * pred.shape[1],
                         "gt_points": gt.shape[0] * gt.shape[1], "seconds": seconds,
                         "cpu_seconds": cpu, "peak_rss_mb": peak, "load": load, **result})  # fmt: skip
            print(f"{name:6s} {seconds:6.1f} s (cpu {cpu:5.1f} s, load {load:.1f})  "
                  f"peak {peak:6.0f} MB  F1@3mm {result['f1_3mm_30deg']:.3f}  "
                  f"chamfer {result['chamfer_mm']:.2f} mm", flush=True)  # fmt: skip
            del pred
    if out:
        lines = [
            "# Reconstruction metrics",
            "",
            f"`python benchmarks/bench_metrics.py` on {platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} cores. Ground truth: dense `{category}` seed 0; predictions: "
            f"{COPIES} noisy copies of it (see the script). `recon.metrics.scores`, exact, "
            "every point, in a fresh process; peak RSS includes the loaded inputs. "
            "Goal: < 30 s per case.",
            "",
            "The machine is shared: `load` is the 1-minute load average when the case "
            "started (2 = both cores busy with other work). CPU seconds (all threads) "
            "are less sensitive to it than wall seconds.",
            "",
            "| case | pred strands | pred points | gt strands | gt points | seconds | CPU seconds "
            "| peak RSS (MB) | load | P / R @2mm,20° | F1 @2 / 3 / 4 mm | Chamfer (mm) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            lines.append(
                f"| {r['case']} | {r['pred_strands']} | {r['pred_points']} | {r['gt_strands']} | "
                f"{r['gt_points']} | {r['seconds']:.1f} | {r['cpu_seconds']:.1f} | "
                f"{r['peak_rss_mb']:.0f} | {r['load']:.1f} | "
                f"{r['precision_2mm_20deg']:.3f} / {r['recall_2mm_20deg']:.3f} | "
                f"{r['f1_2mm_20deg']:.3f} / {r['f1_3mm_30deg']:.3f} / {r['f1_4mm_40deg']:.3f} | "
                f"{r['chamfer_mm']:.2f} |"
            )
        out.write_text("\n".join(lines) + "\n" + _later_sections(out))
    return rows


def _later_sections(path: Path) -> str:
    """The part of ``path`` from its first ``## `` heading on (with a blank line
    before it), or "" when there is none or no file."""
    if not path.is_file():
        return ""
    text = path.read_text()
    at = text.find("\n## ")
    return "" if at < 0 else "\n" + text[at + 1 :]


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--category", default="long_wavy")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "METRICS.md")
    a = ap.parse_args()
    main(a.category, a.out)
