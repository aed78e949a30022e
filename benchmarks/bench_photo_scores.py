"""Time the photo cue of the hair geometry: ``recon.geometry.photo.photo_scores``
against its plain reference ``photo_scores_reference``.

    python benchmarks/bench_photo_scores.py                  # one 1024-ray chunk
    python benchmarks/bench_photo_scores.py --capture DIR    # stage 1b on a capture, in turn

Without ``--capture``: one chunk as ``recon.geometry.lines.line_points`` makes
them (1,024 rays, 28 depths, 7 x 7 patches, 4 neighbouring views of 512 x 512
random texture), milliseconds per chunk, the two in turn ``--repeat`` times.
With ``--capture``: the whole of ``recon.geometry.hair_geometry`` on the
capture's views (orientation maps cached under ``--work``), with each scorer in
turn, seconds and line points per run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch


def chunk(repeat: int) -> None:
    from recon.camera import orbit_cameras
    from recon.geometry.photo import PhotoView, photo_scores, photo_scores_reference

    cams = orbit_cameras(16, 512, target=(0.0, 0.0, 0.0))
    rng = np.random.default_rng(0)
    views = [
        PhotoView.build(c, (rng.random((512, 512, 3)) * 255).astype(np.uint8)) for c in cams[:5]
    ]
    g = torch.Generator().manual_seed(0)
    uv = torch.rand(1024, 2, generator=g) * 400 + 56
    near = float(np.linalg.norm(cams[0].center)) - 0.1
    depths = near + 0.001 * torch.arange(28.0)[None].expand(1024, -1)
    seen = torch.rand(1024, 28, 4, generator=g) > 0.2
    for _ in range(repeat):
        for name, fn in (("photo_scores", photo_scores), ("reference", photo_scores_reference)):
            t = time.perf_counter()
            for _ in range(3):
                fn(views[0], uv, depths, views[1:], seen, 3)
            print(f"{name}: {(time.perf_counter() - t) / 3 * 1000:.0f} ms per chunk", flush=True)


def capture(folder: Path, work: Path, repeat: int) -> None:
    import recon.geometry.lines as lines
    from prior.head import template_head
    from recon.capture import load_capture
    from recon.geometry import hair_geometry
    from recon.geometry.photo import photo_scores, photo_scores_reference
    from recon.stages import alignment, load_views, orientations

    cap = load_capture(folder)
    views = load_views(cap, 512)
    orients = orientations(views, work / "orient")
    align, head = alignment(cap, work, 0), template_head()
    try:
        for _ in range(repeat):
            for name, fn in (("photo_scores", photo_scores), ("reference", photo_scores_reference)):
                lines.photo_scores = fn
                t = time.perf_counter()
                geo = hair_geometry(views, orients, align, head)
                print(f"{name}: stage 1b {time.perf_counter() - t:.1f} s, "
                      f"{len(geo.points)} line points", flush=True)  # fmt: skip
    finally:
        lines.photo_scores = photo_scores


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--capture", type=Path, help="a capture folder (default: one synthetic chunk)")
    ap.add_argument("--work", type=Path, default=Path("bench-photo"),
                    help="where the capture's orientation maps are cached")  # fmt: skip
    ap.add_argument("--repeat", type=int, default=2, help="runs of each, in turn")
    args = ap.parse_args()
    if args.capture:
        capture(args.capture, args.work, args.repeat)
    else:
        chunk(args.repeat)
