"""The look of a synthetic capture: docs/render_views.jpg.

    python benchmarks/render_figure.py

Renders three benchmark grooms (held-out seeds) with the default
``RenderConfig`` at 512² from benchmark cameras, plus a 1:1 crop of the
hair, the ground-truth orientation of the same view (hue = 2θ) and its hair mask.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from prior.head import template_head
from prior.synth import generate
from recon.bench import SCENES
from recon.camera import orbit_cameras
from recon.orientation import orientation_preview
from recon.render import RenderConfig, make_scene, render_view

DOCS = Path(__file__).resolve().parents[1] / "docs"


def main() -> Path:
    cfg = RenderConfig()
    cams = orbit_cameras(
        cfg.views, cfg.size, target=cfg.target, distance=cfg.distance,
        elevations_deg=cfg.elevations_deg, fov_deg=cfg.fov_deg, seed=cfg.seed,
    )  # fmt: skip
    head = template_head().mesh
    tiles = []
    for name, view in (("bob", 1), ("long_wavy", 4), ("ponytail", 2)):
        scene_spec = next(s for s in SCENES if s.name == name)
        groom = generate(scene_spec.category, scene_spec.seed, roots="dense").strands.points
        rendered = render_view(make_scene(groom, head, cfg), cams[view], view)
        image = rendered.image[..., ::-1].copy()
        cv2.putText(image, name, (12, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
        tiles.append(image)
        if name == "long_wavy":
            crop = rendered.image[120:376, 128:384, ::-1]
            orient = orientation_preview(rendered.orient, rendered.conf)[120:376, 128:384]
            mask = np.repeat(rendered.mask[120:376, 128:384, None], 3, 2).astype(np.uint8) * 255
    top = np.concatenate(tiles, 1)
    bottom = np.concatenate([crop, orient, mask], 1)
    bottom = cv2.resize(bottom, (top.shape[1], top.shape[1] // 3), interpolation=cv2.INTER_NEAREST)
    out = DOCS / "render_views.jpg"  # a photo-like image: JPEG keeps the repo small
    cv2.imwrite(str(out), np.concatenate([top, bottom], 0), [cv2.IMWRITE_JPEG_QUALITY, 88])
    return out


if __name__ == "__main__":
    print(main())
