"""16 random grooms from the shipped prior: a contact sheet and a penetration check.

    python benchmarks/prior_samples.py [--weights DIR] [-o IMAGE]

Writes docs/prior_samples.png (seeds 0-15, front and back views of the guide
strands as `groomfit sample --seed N` writes them: decoded, then bent out of
the head by the penetration correction of paper App. C) and prints the share
of guide vertices inside the head, as decoded and as written (trimesh's
ray-cast inside test, independent of the SDF the correction uses).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import torch

from prior.model import GroomPrior
from prior.preview import render_groom

DOCS = Path(__file__).resolve().parents[1] / "docs"


def main(weights: str | None = None, image: Path = DOCS / "prior_samples.png") -> dict:
    """Sample, write the contact sheet to ``image`` and return the penetration shares."""
    prior = GroomPrior.load(weights)
    head = prior.head
    tiles, inside, inside_decoded, bent, total = [], 0, 0, 0, 0
    with torch.no_grad():
        for seed in range(16):
            decoded = prior.decode(prior.sample(seed))
            written, report = decoded.out_of_head(head)
            bent += report["bent"]
            inside_decoded += int(head.mesh.contains(decoded.groom(0).points.reshape(-1, 3)).sum())
            pts = written.groom(0).points.numpy()
            flat = pts.reshape(-1, 3)
            inside += int(head.mesh.contains(flat).sum())
            total += len(flat)
            pair = np.concatenate(
                [render_groom(pts, head, v, size=200) for v in ("front", "back")], 1
            )
            cv2.putText(
                pair,
                f"seed {seed}",
                (6, 18),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.5,
                (20, 20, 20),
                1,
                cv2.LINE_AA,
            )
            tiles.append(pair)
    rows = [np.concatenate(tiles[i : i + 4], 1) for i in range(0, 16, 4)]
    Path(image).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(image), cv2.cvtColor(np.concatenate(rows, 0), cv2.COLOR_RGB2BGR))
    result = {
        "samples": 16,
        "vertices": total,
        "inside_fraction_decoded": inside_decoded / total,
        "inside_fraction": inside / total,
        "guides_bent": bent,
    }
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", help="a folder of prior weights (default: the shipped ones)")
    ap.add_argument("-o", "--output", type=Path, default=DOCS / "prior_samples.png",
                    help="contact sheet to write (default docs/prior_samples.png)")  # fmt: skip
    args = ap.parse_args()
    main(args.weights, args.output)
