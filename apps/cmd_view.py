"""``groomfit view``: a run, a capture or a groom file in an interactive 3D viewer."""

from __future__ import annotations

import time
from pathlib import Path

from prior import GroomfitError


def add_parser(sub) -> None:
    from recon.viewer.display import COLOR_MODES
    from recon.viewer.server import DEFAULT_MAX_STRANDS, DRAW_MODES

    p = sub.add_parser(
        "view",
        help="look at a run, a capture or a groom file in the browser",
        description="Serve an interactive 3D view (viser, in any browser) of PATH: a run folder "
        "of groomfit reconstruct (the groom, guides, head, cameras with their photos, the line "
        "field and hair volume, the ground truth when the capture has gt/), a capture folder "
        "(cameras, photos, masks) or any groom file groomfit reads. Click a camera to look "
        "through it. For a run, the Refine panel densifies the fitted guides again with other "
        "wisps, stickiness and noise and exports the result under a new name. The groom is "
        "subsampled for display; no file of the run is changed.",
    )
    p.add_argument(
        "path", type=Path, metavar="PATH", help="run folder, capture folder or groom file"
    )
    p.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1; 0.0.0.0 for other machines)")  # fmt: skip
    p.add_argument("--max-strands", type=int, default=DEFAULT_MAX_STRANDS, metavar="N",
                   help=f"strands drawn (default {DEFAULT_MAX_STRANDS})")  # fmt: skip
    p.add_argument("--color", choices=COLOR_MODES, default="direction",
                   help="groom colours (default direction; error needs the capture's gt/)")  # fmt: skip
    p.add_argument("--draw", choices=DRAW_MODES, default="points",
                   help="draw the strands as points (default; fast without a GPU) or lines")  # fmt: skip
    p.add_argument("--max-image-size", type=int, default=512, metavar="PX",
                   help="longest side of the photos shown (default 512)")  # fmt: skip
    p.add_argument("--html", type=Path, metavar="FILE",
                   help="write the 3D view as one offline HTML page instead of serving it")  # fmt: skip
    p.set_defaults(run=run)


def run(args) -> int:
    from recon.viewer import load_view_scene, scene_html, serve
    from recon.viewer.server import check_port

    if args.max_strands < 1:
        raise GroomfitError("--max-strands must be >= 1")
    if args.html is None:
        check_port(args.host, args.port)  # before the seconds of loading
    t0 = time.perf_counter()
    scene = load_view_scene(args.path, args.max_image_size)
    if args.html is not None:
        args.html.parent.mkdir(parents=True, exist_ok=True)
        args.html.write_text(
            scene_html(scene, max_strands=args.max_strands, color=args.color, draw=args.draw)
        )
        print(f"wrote {args.html} ({scene.title})")
        return 0
    viewer = serve(scene, host=args.host, port=args.port, max_strands=args.max_strands,
                   color=args.color, draw=args.draw)  # fmt: skip
    shown = "localhost" if args.host in ("127.0.0.1", "0.0.0.0") else args.host
    print(f"viewing {scene.title} at http://{shown}:{args.port} "
          f"(loaded in {time.perf_counter() - t0:.1f} s; Ctrl+C to stop)", flush=True)  # fmt: skip
    try:
        while True:
            time.sleep(3600)
    finally:
        viewer.server.stop()
