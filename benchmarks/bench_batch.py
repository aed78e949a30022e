"""``groomfit batch`` on three captures: one after another, two local workers, Ray.

    python benchmarks/bench_batch.py [--root DIR] [--out benchmarks/BATCH.md]

The captures: the bundled demo capture and two benchmark scenes (bob and
short_curly, rendered by ``groomfit bench`` into the cache folder; run it
once first), all at ``--max-image-size 160 --dense-steps 0`` so the three
batches take minutes, not an hour. Each configuration is one ``groomfit
batch`` into ``ROOT/<configuration>``; a configuration whose batch.json is
complete is tabulated again instead of rerun (delete its folder to rerun).
The wall time is the batch's own (``batch.json``'s ``seconds``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

from prior.head import cache_dir

REPO = Path(__file__).resolve().parents[1]
FLAGS = ["--max-image-size", "160", "--dense-steps", "0", "--score-points", "100000"]
CONFIGURATIONS = {
    "seq": ["--engine", "local", "--workers", "1"],
    "local2": ["--engine", "local", "--workers", "2"],
    "ray2": ["--engine", "ray"],
}
WORDS = {"seq": "one after another (`--workers 1`)", "local2": "2 local workers (`--workers 2`)",
         "ray2": "local Ray instance (`--engine ray`)"}  # fmt: skip


def captures() -> list[Path]:
    scenes = cache_dir() / "bench-scenes"
    paths = [REPO / "examples" / "demo_capture", scenes / "bob", scenes / "short_curly"]
    missing = [str(p) for p in paths if not (p / "images").is_dir()]
    if missing:
        raise SystemExit(f"missing captures {missing}: run `groomfit bench --scenes bob "
                         "short_curly --methods mean` once to render the scenes")  # fmt: skip
    return paths


def _complete(out: Path) -> dict | None:
    try:
        doc = json.loads((out / "batch.json").read_text())
    except (OSError, ValueError):
        return None
    rows = doc["captures"].values()
    return doc if doc["seconds"] and all(r["status"] != "running" for r in rows) else None


def main(root: Path, out: Path | None) -> dict:
    results = {}
    for name, flags in CONFIGURATIONS.items():
        folder = root / name
        if (doc := _complete(folder)) is None:
            shutil.rmtree(folder, ignore_errors=True)
            cmd = [sys.executable, "-m", "apps", "batch", *map(str, captures()), "-o",
                   str(folder), *flags, *FLAGS]  # fmt: skip
            print(" ".join(cmd), flush=True)
            subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL)
            doc = _complete(folder)
            if doc is None:
                raise SystemExit(f"{name}: the batch did not finish (see {folder}/batch-logs)")
        results[name] = {**doc, "_folder": str(folder)}
        print(f"{name}: {doc['seconds']:.0f} s", flush=True)
    if out:
        out.write_text(_table(results))
        print(f"wrote {out}")
    return results


def _table(results: dict) -> str:
    seq = results["seq"]["seconds"]
    lines = [
        "# Batch runs",
        "",
        f"`python benchmarks/bench_batch.py` on {platform.machine()}, {os.cpu_count()} cores: "
        "`groomfit batch` on the demo capture and the bob and short_curly benchmark scenes "
        f"with `{' '.join(FLAGS)}`, three ways. Wall time is the batch's own (batch.json).",
        "",
        "| how | wall time (s) | against one after another | CPUs per capture |",
        "|---|---|---|---|",
    ]
    for name, doc in results.items():
        lines.append(f"| {WORDS[name]} | {doc['seconds']:.0f} | {doc['seconds'] / seq:.2f} "
                     f"| {doc['cpus_per_task']} |")  # fmt: skip
    lines += [
        "",
        "Three captures on two workers take two rounds: the third runs alone on one core, so "
        "the best ratio here is 2/3 unless a capture with one thread is faster than with two "
        "(torch's second thread gains little on these fits). The Ray row against the local one "
        "is Ray's overhead (its start, a worker per task).",
        "",
        "Per capture (the 2-local-worker batch, `OUT/batch.md`):",
        "",
    ]
    lines += (Path(results["local2"]["_folder"]) / "batch.md").read_text().splitlines()[4:]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=Path("bench-batch"),
                        help="where the three batches go (default ./bench-batch)")  # fmt: skip
    parser.add_argument("--out", type=Path, help="write the result table (markdown) here")
    args = parser.parse_args()
    main(args.root, args.out)
