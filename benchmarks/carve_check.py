"""What stage 5c does to the truth and to a run's groom, and what that does to F1.

    python benchmarks/carve_check.py CAPTURE RUN [--threshold 0.5] [--snap-steps 30]

``CAPTURE`` is a rendered capture with its ground truth (a bench scene),
``RUN`` a finished ``groomfit reconstruct`` of it (its ``orient/``,
``head_transform.json``, ``metrics.json`` and ``groom.data`` are used; run it
with ``--snap-steps 0 --carve 1`` to see the stage's effect on a groom it has
not touched). Prints the quantiles of the carved fraction
(:func:`recon.silhouette.carved_fraction`, with the run's view trusts) of the
truth's strands and the run's, and F1 at 3 mm / 30 deg of the run's groom
before, after dropping the strands more than ``--threshold`` carved, and
after fitting them into the masks first (:func:`recon.silhouette.fit_to_masks`,
``--snap-steps``; 0 skips it), scored as ``groomfit bench`` scores.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import torch


def main(capture: Path, run: Path, threshold: float = 0.5, snap_steps: int = 30) -> dict:
    from prior.formats import read_curves
    from prior.model import GroomPrior
    from prior.strands import Curves
    from recon import stages
    from recon.bench.run import strands_100
    from recon.capture import load_capture
    from recon.config import preset_config
    from recon.metrics import scores
    from recon.silhouette import carved_fraction, fit_to_masks

    cfg = preset_config("fast")
    cap = load_capture(capture)
    views = stages.load_views(cap, cfg.run.max_image_size)
    orient = stages.orientations(views, run / "orient", reuse=True)
    with tempfile.TemporaryDirectory() as tmp:  # alignment reads RUN, writes nothing there
        (Path(tmp) / "head_transform.json").write_bytes((run / "head_transform.json").read_bytes())
        align = stages.alignment(cap, Path(tmp), cfg.run.seed, reuse=True)
    metrics = json.loads((run / "metrics.json").read_text())
    agreement = (metrics.get("geometry") or {}).get("view_agreement")
    objective = stages.objective(views, orient, align, GroomPrior.load().head, cfg,
                                 agreement=agreement)  # fmt: skip

    def template(curves) -> torch.Tensor:
        p = strands_100(curves)
        p = align.to_template(p.reshape(-1, 3)).reshape(p.shape)
        return torch.from_numpy(np.ascontiguousarray(p)).float()

    def carved(strands: torch.Tensor) -> np.ndarray:
        return carved_fraction(strands, objective).numpy()

    def kept(strands: torch.Tensor, frac: np.ndarray) -> Curves:
        keep = strands[torch.from_numpy(frac <= threshold)].numpy()
        out = align.to_capture(keep.reshape(-1, 3)).astype(np.float32)
        return Curves(out, np.full(len(keep), keep.shape[1]))

    truth = read_curves(next((capture / "gt").glob("groom.*")))
    groom = read_curves(run / "groom.data")
    tmpl = template(groom)
    frac_truth, frac_run = carved(template(truth)), carved(tmpl)
    gt = strands_100(truth)
    before = scores(groom, gt, max_points=300_000)
    after = scores(kept(tmpl, frac_run), gt, max_points=300_000)
    results = [("before", before), ("after", after)]
    snap = None
    if snap_steps > 0:
        fitted, snap = fit_to_masks(tmpl.numpy(), objective, steps=snap_steps)
        fitted = torch.from_numpy(fitted)
        results.append(("fitted", scores(kept(fitted, carved(fitted)), gt, max_points=300_000)))

    def quantiles(x: np.ndarray) -> dict:
        return {f"{q:g}": round(float(np.quantile(x, q)), 3) for q in (0.5, 0.9, 0.99)}

    out = {
        "truth_quantiles": quantiles(frac_truth),
        "run_quantiles": quantiles(frac_run),
        "dropped": int((frac_run > threshold).sum()),
        "strands": len(frac_run),
        "fit_to_masks": snap,
        **{f"{k}_{name}": round(float(m[k]), 4) for name, m in results
           for k in ("f1_3mm_30deg", "precision_3mm_30deg", "recall_3mm_30deg")},
    }  # fmt: skip
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("capture", type=Path, help="a rendered capture with gt/")
    ap.add_argument("run", type=Path, help="a finished reconstruction of it")
    ap.add_argument("--threshold", type=float, default=0.5, help="the --carve fraction")
    ap.add_argument("--snap-steps", type=int, default=30, help="the --snap-steps (0: carve only)")
    a = ap.parse_args()
    main(a.capture, a.run, a.threshold, a.snap_steps)
