"""``groomfit geometry``: the multi-view hair volume and 3D line field of a capture."""

from __future__ import annotations

import time
from pathlib import Path

from prior import GroomfitError

_SETTINGS = (
    ("voxel_mm", float, "edge of the hair volume's voxels, mm"),
    ("k", int, "views that may wrongly carve a hair voxel (wrong masks, bumped cameras)"),
    ("stride", int, "every STRIDE-th mask pixel per axis starts a ray"),
    ("depth_range_mm", float, "how far behind the hull surface each ray is searched, mm"),
    ("max_angle_deg", float, "largest angle between a tangent and an agreeing view's plane"),
    ("min_inliers", int, "views that must agree on a point"),
    ("min_confidence", float, "confidence in [0, 1] a point needs"),
    ("depth_cue", str, "what picks each ray's depth: photo (image patches agree with the "
     "neighbouring views) or orientation (2D orientations agree; for photos whose lighting "
     "changes between views)"),
    ("patch_radius", int, "radius of the photo cue's patches, px"),
    ("photo_views", int, "neighbouring views each view's patches are compared with"),
    ("min_photo", float, "mean normalised cross-correlation in [-1, 1] a point's patches need"),
    ("confirm_views", int, "neighbouring views that must have found a point at the same depth "
     "(0: no check)"),
    ("confirm_mm", float, "how close that point must be, mm"),
)  # fmt: skip


def add_parser(sub) -> None:
    from recon.geometry import GeometryConfig

    default = GeometryConfig()
    p = sub.add_parser(
        "geometry",
        help="hair volume + 3D line field of a capture",
        description="Carve the hair volume from the masks and find oriented 3D points on its "
        "outer surface whose 2D orientations agree across the views. Writes DIR/geometry/"
        "lines.ply (binary PLY, float x y z nx ny nz: metres and the unit undirected strand "
        "tangent, in the export frame) and DIR/geometry/volume.npz (occupancy grid in the "
        "template head frame, with its origin, voxel size and the map to the export frame). "
        "With ground truth in CAPTURE/gt/ it reports precision and the covered fraction of "
        "the visible hair surface.",
    )
    p.add_argument("capture", type=Path, metavar="CAPTURE", help="capture folder")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="DIR", help="output folder")
    for name, kind, text in _SETTINGS:
        p.add_argument("--" + name.replace("_", "-"), type=kind, default=getattr(default, name),
                       help=f"{text} (default {getattr(default, name)})")  # fmt: skip
    p.add_argument("--max-size", type=int, default=512, help="longest image side, px (512)")
    p.add_argument("--frame", choices=("capture", "head"), default="capture",
                   help="frame of lines.ply (default capture)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="head alignment seed (0)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    import resource

    from apps.output import print_json
    from prior.head import template_head
    from recon.capture import load_capture
    from recon.geometry import GeometryConfig, hair_geometry
    from recon.geometry.files import export_matrix, save_volume, to_frame, write_lines
    from recon.stages import alignment, load_views, orientations

    cfg = GeometryConfig(**{name: getattr(args, name) for name, _, _ in _SETTINGS})
    if args.max_size < 32:
        raise GroomfitError(f"--max-size must be >= 32, not {args.max_size}")
    capture = load_capture(args.capture)
    out = args.output / "geometry"
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    views = load_views(capture, args.max_size)
    orients = orientations(views, args.output / "orient")
    align = alignment(capture, args.output, args.seed)
    head = template_head()
    say = (lambda m: None) if args.json else (lambda m: print(f"geometry: {m}", flush=True))
    geo = hair_geometry(views, orients, align, head, cfg, progress=say)
    matrix = export_matrix(align, args.frame)
    points, tangents = to_frame(geo.points, geo.tangents, matrix)
    write_lines(out / "lines.ply", points, tangents)
    save_volume(out / "volume.npz", geo.volume, matrix)
    seconds = time.perf_counter() - start
    summary = {
        "points": len(points),
        "voxels": int(geo.volume.occupied.sum()),
        "seconds": round(seconds, 2),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "lines": str(out / "lines.ply"),
        "volume": str(out / "volume.npz"),
    }
    truth = sorted((args.capture / "gt").glob("groom.*"))
    if truth and len(points):
        summary.update(_truth_scores(truth[0], geo, align, views, head))
    if args.json:
        print_json(summary)
        return 0
    print(f"wrote {len(points)} oriented points and a {summary['voxels']}-voxel volume to {out} "
          f"in {seconds:.1f} s")  # fmt: skip
    if "precision_3mm_30deg" in summary:
        print(f"against gt: precision {summary['precision_3mm_30deg']:.3f} at (3 mm, 30 deg), "
              f"covering {summary['covered_3mm_30deg']:.3f} of the visible hair surface")  # fmt: skip
    return 0


def _truth_scores(path: Path, geo, align, views, head) -> dict:
    """Precision and covered fraction in the capture frame (where gt/ lives)."""
    import numpy as np

    from prior.formats import read_curves
    from recon.geometry.files import export_matrix, to_frame
    from recon.geometry.score import dense_truth, line_scores, visible_points

    gt = dense_truth(read_curves(path))
    points, tangents = to_frame(geo.points, geo.tangents, export_matrix(align, "capture"))
    head_verts = align.to_capture(np.asarray(head.mesh.vertices))
    visible = visible_points(gt.points, [v.camera for v in views], head_verts, head.mesh.faces)
    return {k: round(v, 4) for k, v in line_scores(points, tangents, gt, visible).items()}
