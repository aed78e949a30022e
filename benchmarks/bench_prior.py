"""Prior speed: loading the shipped weights and decoding hairstyle codes.

    python benchmarks/bench_prior.py [--out benchmarks/PRIOR.md]

Goals (SPEC section 4 / issue 4): weights load < 2 s; one hairstyle code
decoded to ~300 guide strands < 0.5 s, on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import torch


def main(out: Path | None) -> dict:
    from prior.head import template_head

    template_head()  # the head is shared with every other command: not part of loading weights
    t = time.perf_counter()
    from prior.model import GroomPrior

    prior = GroomPrior.load()
    load_s = time.perf_counter() - t
    with torch.no_grad():
        prior.decode(prior.sample(0))  # warm-up
        times = []
        for seed in range(20):
            h = prior.sample(seed)
            t = time.perf_counter()
            g = prior.decode(h)
            times.append(time.perf_counter() - t)
    times.sort()
    row = {"load_s": load_s, "decode_median_s": times[len(times) // 2], "decode_max_s": times[-1],
           "guides": int(g.strands.shape[1])}  # fmt: skip
    text = "\n".join([
        "# Prior speed",
        "",
        f"`python benchmarks/bench_prior.py` on {platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__} ({torch.get_num_threads()} threads).",
        "",
        "| what | seconds | goal |",
        "|---|---|---|",
        f"| load strand-VAE + hairstyle-VAE weights | {load_s:.3f} | < 2 |",
        f"| decode one hairstyle code to {row['guides']} guide strands (median of 20) | {row['decode_median_s']:.4f} | < 0.5 |",
        f"| the same, slowest of 20 | {row['decode_max_s']:.4f} | |",
        "",
    ])  # fmt: skip
    print(text)
    if out:
        out.write_text(text)
    return row


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "PRIOR.md")
    main(ap.parse_args().out)
