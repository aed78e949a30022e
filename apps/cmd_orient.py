"""``groomfit orient``: 2D orientation and confidence maps of a capture."""

from __future__ import annotations

import time
from pathlib import Path

from prior import GroomfitError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "orient",
        help="orientation + confidence maps of every view",
        description="Filter every view of CAPTURE with a Gabor bank and write, per view, "
        "<stem>_orient.npy (float32 HxW, radians in [0, pi) from image +x towards +y, NaN "
        "outside the hair mask), <stem>_conf.npy (float32 HxW, 0 outside) and a colour "
        "preview <stem>_orient.png. When the capture carries ground truth (gt/orient/, as "
        "rendered captures do) the error against it is reported too.",
    )
    p.add_argument("capture", type=Path, metavar="CAPTURE", help="capture folder")
    p.add_argument("-o", "--output", type=Path, required=True, help="folder for the maps")
    p.add_argument(
        "--orientations", type=int, default=32, help="filters in the bank, 2-180 (default 32)"
    )
    p.add_argument("--wavelength", type=float, default=4.0, help="Gabor wavelength, px (4)")
    p.add_argument("--sigma", type=float, default=1.8, help="Gabor sigma, px (1.8)")
    p.add_argument("--gamma", type=float, default=0.75, help="Gabor aspect ratio (0.75)")
    p.add_argument(
        "--iterations", type=int, default=0, help="confidence re-filtering passes (default 0)"
    )
    p.add_argument("--auto-masks", action="store_true", help="estimate missing hair masks")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--no-preview", action="store_true", help="skip the PNG previews")
    p.add_argument("--json", action="store_true", help="print a summary as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    import numpy as np
    import torch

    from apps.output import print_json
    from recon.capture import load_capture
    from recon.orientation import (
        CONFIDENT,
        OrientationConfig,
        angular_error_deg,
        orientation_maps,
        save_orientation,
    )

    cfg = OrientationConfig(
        n_orient=args.orientations,
        wavelength=args.wavelength,
        sigma=args.sigma,
        gamma=args.gamma,
        iterations=args.iterations,
    )
    try:
        device = torch.device(args.device)
    except RuntimeError:
        raise GroomfitError(f"--device {args.device!r} is not a torch device") from None
    capture = load_capture(args.capture, auto_masks=args.auto_masks)
    args.output.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    errors, confident, per_view = [], [], {}
    gt_dir = args.capture / "gt" / "orient"
    for view in capture.views:
        theta, conf = orientation_maps(view.image[None], view.mask[None], cfg, device=device)
        theta, conf = theta[0], conf[0]
        theta = theta.cpu().numpy() if hasattr(theta, "cpu") else np.asarray(theta)
        conf = conf.cpu().numpy() if hasattr(conf, "cpu") else np.asarray(conf)
        save_orientation(args.output, view.stem, theta, conf, preview=not args.no_preview)
        sure = view.mask & (conf >= CONFIDENT)
        stats = {"confident_fraction": float(sure.sum() / max(view.mask.sum(), 1))}
        gt_path = gt_dir / f"{view.stem}_orient.npy"
        if gt_path.is_file():
            gt = np.load(gt_path)
            if gt.shape == theta.shape:
                both = sure & np.isfinite(gt)
                err = angular_error_deg(theta[both], gt[both])
                errors.append(np.asarray(err))
                stats["gt_median_error_deg"] = float(np.median(err)) if both.any() else None
        confident.append(stats["confident_fraction"])
        per_view[view.stem] = stats
    seconds = time.perf_counter() - start
    summary = {
        "views": len(capture.views),
        "seconds": round(seconds, 3),
        "confidence_threshold": CONFIDENT,
        "confident_fraction": float(np.mean(confident)),
        "per_view": per_view,
    }
    if errors:
        summary["gt_median_error_deg"] = float(np.median(np.concatenate(errors)))
    if args.json:
        print_json(summary)
    else:
        print(f"wrote orientation maps of {len(capture.views)} views to {args.output} "
              f"in {seconds:.1f} s; {100 * summary['confident_fraction']:.0f} % of hair pixels "
              f"have confidence >= {CONFIDENT}")  # fmt: skip
        if errors:
            print(f"median error against gt/orient: {summary['gt_median_error_deg']:.2f} deg")
    return 0
