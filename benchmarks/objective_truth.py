"""Does the fit's objective prefer the truth to what the fit found?

    python benchmarks/objective_truth.py CAPTURE RUN [--true-orientation] [--strands 3000]

``CAPTURE`` is a rendered capture with its ground truth (a bench scene, e.g.
``~/.cache/groomfit/bench-scenes/short_curly``), ``RUN`` a finished
``groomfit reconstruct`` of it (its ``orient/``, ``head_transform.json`` and
``groom.data`` are used). Prints the image terms of the stage-5 objective
(dense strands scored alone, as the dense fit scores them: ``--strands`` drawn
at random, the mean of three draws, views weighted by their losses) for the
truth, for the truth's own guides densified (bilinear, blending whole strands
or keeping the detail, :mod:`prior.densify`) and for the run's groom. With
``--true-orientation`` the measured orientation maps are replaced by the
render's own (``gt/orient``: the projected tangent of the front-most strand),
which separates the orientation filter's error from the loss's.

Where the run's groom scores lower than the truth, the objective, not the
search, keeps the fit from the truth.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch


def true_orientations(capture: Path, views) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(theta, conf)]`` from ``gt/orient`` (confidence 1 where a strand is in front)."""
    out = []
    for v in views:
        theta = np.load(capture / "gt" / "orient" / f"{v.stem}_orient.npy").astype(np.float32)
        front = np.isfinite(theta)
        theta = np.where(front, np.mod(theta, np.pi), np.nan).astype(np.float32)
        theta[theta >= np.pi] = 0.0
        out.append((theta, front.astype(np.float32)))
    return out


def main(
    capture: Path,
    run: Path,
    true_orientation: bool = False,
    strands: int = 3000,
    orientation_sigma: float | None = None,
) -> dict:
    from hairstyle_real import guides_at_texels  # this folder is on sys.path

    from prior.formats import read_curves
    from prior.model import GroomPrior
    from recon import stages
    from recon.bench.run import strands_100
    from recon.capture import load_capture
    from recon.config import preset_config

    torch.manual_seed(0)
    cfg = preset_config("fast", view_weights="loss")
    if orientation_sigma is not None:
        cfg = preset_config("fast", view_weights="loss", orientation_sigma=orientation_sigma)
    prior = GroomPrior.load()
    cap = load_capture(capture)
    views = stages.load_views(cap, cfg.run.max_image_size)
    if true_orientation:
        orient = true_orientations(capture, views)
    else:
        orient = stages.orientations(views, run / "orient", reuse=True)
    with tempfile.TemporaryDirectory() as tmp:  # alignment reads RUN, writes nothing there
        (Path(tmp) / "head_transform.json").write_bytes((run / "head_transform.json").read_bytes())
        align = stages.alignment(cap, Path(tmp), cfg.run.seed, reuse=True)
    objective = stages.objective(views, orient, align, prior.head, cfg)

    def template(curves) -> np.ndarray:
        p = strands_100(curves)
        return align.to_template(p.reshape(-1, 3)).reshape(p.shape)

    truth = template(read_curves(next((capture / "gt").glob("groom.*"))))
    guides, present = guides_at_texels(prior, torch.as_tensor(truth, dtype=torch.float32))
    grooms = {"truth": truth}
    for name, sigma in (("truth guides, whole", 0.0), ("truth guides, detail", 0.01)):
        dense = prior.densify(guides, present, method="bilinear", detail_sigma=sigma)[0]
        grooms[name] = dense.points.numpy()
    grooms["run"] = template(read_curves(run / "groom.data"))
    rng = np.random.default_rng(0)
    every = torch.ones(strands, dtype=torch.bool)
    results = {}
    with torch.no_grad():
        for name, pts in grooms.items():
            draws = []
            for _ in range(3):
                pick = rng.choice(len(pts), min(strands, len(pts)), replace=False)
                total, terms = objective(torch.from_numpy(pts[pick]).float(), every[: len(pick)],
                                         interpolate=False)  # fmt: skip
                draws.append([float(total), terms["orientation"], terms["outside"],
                              terms["coverage"]])  # fmt: skip
            results[name] = dict(zip(("loss", "orientation", "outside", "coverage"),
                                     np.mean(draws, 0).tolist(), strict=True))  # fmt: skip
    which = "render's own" if true_orientation else "measured"
    print(f"\n{capture.name}, {which} orientation maps, {strands} dense strands per draw\n")
    print("| groom | loss | orientation sin² | outside px | coverage px |")
    print("|---|---:|---:|---:|---:|")
    for name, r in results.items():
        print(f"| {name} | {r['loss']:.4f} | {r['orientation']:.4f} | {r['outside']:.4f} | "
              f"{r['coverage']:.3f} |")  # fmt: skip
    return results


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("capture", type=Path, help="a rendered capture with gt/")
    ap.add_argument("run", type=Path, help="a finished reconstruction of it")
    ap.add_argument("--true-orientation", action="store_true",
                    help="use the render's own orientation maps (gt/orient)")  # fmt: skip
    ap.add_argument("--strands", type=int, default=3000, help="dense strands per draw")
    ap.add_argument(
        "--orientation-sigma",
        type=float,
        default=None,
        help="score with this --orientation-sigma (default: the preset's)",
    )
    a = ap.parse_args()
    main(a.capture, a.run, a.true_orientation, a.strands, a.orientation_sigma)
