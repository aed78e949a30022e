"""``groomfit render``: a synthetic capture of a groom (benchmark scenes, demo)."""

from __future__ import annotations

import time
from pathlib import Path

from prior import GroomfitError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "render",
        help="render a groom into a synthetic capture folder",
        description="Render GROOM (any groomfit format, head frame, metres unless the file says "
        "otherwise) on the template head (or --head MESH) from cameras on rings around the head. "
        "Writes images/, masks/, a COLMAP model in sparse/0 and the ground truth in gt/ "
        "(groom, 2D orientation maps, head transform). The same arguments give the same files.",
    )
    p.add_argument("groom", type=Path, metavar="GROOM", help="groom file to render")
    p.add_argument("-o", "--output", type=Path, required=True, help="capture folder to write")
    p.add_argument("--views", type=int, default=16, help="number of views (default 16)")
    p.add_argument("--size", type=int, default=512, help="image width = height (default 512)")
    p.add_argument(
        "--elevations", type=float, nargs="+", default=[-10.0, 20.0, 50.0], metavar="DEG",
        help="camera ring elevations in degrees (default -10 20 50)",
    )  # fmt: skip
    p.add_argument(
        "--distance", type=float, default=0.85, help="camera distance in metres (default 0.85)"
    )
    p.add_argument("--fov", type=float, default=30.0, help="field of view in degrees (default 30)")
    p.add_argument("--supersample", type=int, default=2, help="supersampling factor (default 2)")
    p.add_argument("--head", type=Path, help="head mesh (OBJ/PLY/...) in the groom's frame")
    p.add_argument(
        "--random-frame", action="store_true",
        help="put the capture in a random similarity frame (like SfM); the truth goes to "
        "gt/head_transform.json",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="camera jitter, colour and noise seed")
    p.add_argument("--json", action="store_true", help="print a summary as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    from apps.output import print_json
    from recon.render import RenderConfig, random_similarity, render_capture

    if args.views < 1:
        raise GroomfitError("--views must be at least 1")
    if not 16 <= args.size <= 8192:
        raise GroomfitError("--size must be between 16 and 8192")
    if not 1 <= args.supersample <= 4:
        raise GroomfitError("--supersample must be 1 to 4")
    if args.distance <= 0.2 or not 1.0 < args.fov < 170.0:
        raise GroomfitError("--distance must exceed 0.2 m and --fov lie in (1, 170) degrees")
    if not args.groom.is_file():
        raise GroomfitError(f"{args.groom}: no such file")
    head = None
    if args.head is not None:
        from prior.formats.mesh import read_mesh

        head = read_mesh(args.head)
    cfg = RenderConfig(
        views=args.views,
        size=args.size,
        elevations_deg=tuple(args.elevations),
        distance=args.distance,
        fov_deg=args.fov,
        supersample=args.supersample,
        seed=args.seed,
    )
    frame = random_similarity(args.seed) if args.random_frame else None
    start = time.perf_counter()
    cameras = render_capture(
        args.groom, args.output, cfg, head_mesh=head, frame=frame, progress=not args.json
    )
    summary = {
        "views": len(cameras),
        "size_px": args.size,
        "seconds": round(time.perf_counter() - start, 3),
        "capture": str(args.output),
    }
    if args.json:
        print_json(summary)
    else:
        print(f"wrote {len(cameras)} views to {args.output} in {summary['seconds']:.1f} s")
    return 0
