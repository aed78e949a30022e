"""``groomfit calibrate``: structure from motion on raw photos (pycolmap, CPU)."""

from __future__ import annotations

import math
import sys
import time
import warnings
from pathlib import Path

from prior import GroomfitError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="run SfM on raw photos and write a capture folder",
        description="Run structure from motion (COLMAP through pycolmap, on the CPU: SIFT "
        "features, exhaustive matching, incremental mapping) on the photos in IMAGES and write "
        "the capture folder CAPTURE that `groomfit reconstruct` reads: images/ (copies of the "
        "photos), masks/ (with --masks), sparse/0 (the largest COLMAP model, binary) and "
        "colmap/database.db. Known intrinsics (--focal or --intrinsics, in pixels of the "
        "full-size photos, pixel centres at integer coordinates) are kept fixed during bundle "
        "adjustment.",
    )
    p.add_argument("images", type=Path, metavar="IMAGES", help="folder of photos (>= 3)")
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        metavar="CAPTURE",
        help="capture folder to write",
    )
    p.add_argument(
        "--camera-model", metavar="M",
        help="COLMAP camera model (default SIMPLE_RADIAL; PINHOLE with --intrinsics)",
    )  # fmt: skip
    p.add_argument(
        "--focal", type=float, metavar="PX",
        help="known focal length in pixels (kept fixed; distortion is still estimated)",
    )  # fmt: skip
    p.add_argument(
        "--intrinsics", metavar="FX,FY,CX,CY",
        help="known intrinsics in pixels, optionally followed by the model's distortion "
        "parameters (all kept fixed)",
    )  # fmt: skip
    p.add_argument(
        "--single-camera", dest="single_camera", action="store_true", default=True,
        help="one camera shared by all photos (default; they must share a size)",
    )  # fmt: skip
    p.add_argument(
        "--per-image-camera", dest="single_camera", action="store_false",
        help="estimate intrinsics for each photo separately",
    )  # fmt: skip
    p.add_argument("--masks", type=Path, metavar="DIR", help="hair masks to copy into masks/")
    p.add_argument(
        "--matcher", default="exhaustive", metavar="exhaustive|sequential",
        help="exhaustive (every pair, default) or sequential (neighbours by file name; video)",
    )  # fmt: skip
    p.add_argument(
        "--max-image-size", type=int, metavar="N",
        help="shrink photos whose longer side exceeds N pixels for feature extraction "
        "(default 3200; cameras stay full size)",
    )  # fmt: skip
    p.add_argument(
        "--keep-failed", action="store_true",
        help="when SfM fails, keep what calibrate wrote (the copied photos, colmap/database.db) "
        "to look at; by default a failed run removes it",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print a summary as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    from apps.output import native_output_to_stderr, print_json
    from recon.calibrate import calibrate, parse_intrinsics

    if args.focal is not None and args.intrinsics is not None:
        raise GroomfitError("give --focal or --intrinsics, not both")
    intrinsics = parse_intrinsics(args.intrinsics) if args.intrinsics is not None else None
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught, native_output_to_stderr():
        warnings.simplefilter("always")
        result = calibrate(
            args.images,
            args.output,
            intrinsics=intrinsics,
            focal=args.focal,
            camera_model=args.camera_model,
            single_camera=args.single_camera,
            masks_dir=args.masks,
            max_image_size=args.max_image_size,
            matcher=args.matcher,
            progress=not args.json,
            keep_failed=args.keep_failed,
        )
    for w in caught:
        print(f"groomfit calibrate: warning: {w.message}", file=sys.stderr)
    seconds = round(time.perf_counter() - start, 3)
    error = result.mean_reprojection_px
    summary = {
        "registered": result.registered,
        "unregistered": result.unregistered,
        "num_points": result.num_points,
        "mean_reprojection_px": round(error, 4) if math.isfinite(error) else None,
        "seconds": seconds,
        "capture": str(args.output),
    }
    if args.json:
        print_json(summary)
    else:
        total = len(result.registered) + len(result.unregistered)
        print(
            f"wrote {args.output}: {len(result.registered)}/{total} photos registered, "
            f"{result.num_points} points, {error:.2f} px mean reprojection error, {seconds:.1f} s"
        )
    return 0
