"""Figures of the densification (paper Fig. 10 and Fig. 11 / 18).

    python benchmarks/upsampler_figures.py            # both; the shipped upsampler

- ``docs/upsampler_partings.jpg`` (Fig. 10): three held-out recipe grooms
  with partings, upsampled from their guides by nearest, bilinear and the
  neural upsampler; strands with a vertex inside the head are removed, as
  in the paper, so penetration shows as bald patches along the parting.
  Last column: the per-texel standard deviation of the neural weight map
  over its 5 channels on the UV map, as in the paper (colour range: its
  1st..99th percentile). Bilinear alone and any one-hot copy both give 0.4,
  so the map shows where the weights mix or extrapolate; that happens along
  the parting lines.
- ``docs/refine_params.jpg`` (Fig. 11 / 18): one guide set densified with
  four (noise, wisps, stickiness) settings.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch

from prior.densify import upsample
from prior.guide_grid import neighbours
from prior.head import DENSE_RES, template_head
from prior.refine import RefineConfig, inside_vertices, refine
from prior.synth import generate
from prior.upsampler import VALIDATION_SEEDS, Upsampler, shipped_upsampler
from recon.camera import orbit_cameras
from recon.render import RenderConfig, make_scene, render_view

DOCS = Path(__file__).resolve().parents[1] / "docs"
PARTED = ("centre_part", "side_part", "curtain_bangs")


def _render(points: torch.Tensor, camera, label: str, size: int) -> np.ndarray:
    head = template_head().mesh
    image = render_view(make_scene(points, head, RenderConfig(size=size)), camera).image
    image = image[..., ::-1].copy()  # RGB -> BGR for OpenCV
    cv2.putText(image, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
    return image


def _std_image(weights: torch.Tensor, size: int) -> np.ndarray:
    """The per-texel std of the 5 weights, colour range = its 1st..99th
    percentile over the scalp (bilinear alone is 0.4 everywhere)."""
    nb = neighbours(DENSE_RES)
    std = weights.std(0, unbiased=False)  # (H, W)
    mask = (nb.scatter(torch.ones(1, len(nb), 1))[0, 0] > 0).numpy()
    lo, hi = np.percentile(std.numpy()[mask], [1, 99])
    v = np.clip((std.numpy() - lo) / max(hi - lo, 1e-6), 0, 1)
    img = cv2.applyColorMap((v * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    img[~mask] = 40
    img = cv2.resize(img, (size, int(size * DENSE_RES[0] / DENSE_RES[1])),
                     interpolation=cv2.INTER_NEAREST)  # fmt: skip
    out = np.full((size, size, 3), 40, np.uint8)
    y0 = (size - img.shape[0]) // 2
    out[y0 : y0 + img.shape[0]] = img
    label = f"weight std {lo:.2f}-{hi:.2f} (UV)"
    cv2.putText(out, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
    return out


def partings_figure(model: Upsampler, size: int = 320,
                    seed: int = 1_000_000 + VALIDATION_SEEDS) -> Path:  # fmt: skip
    head = template_head()
    cam = orbit_cameras(1, size, target=(0.0, 0.06, 0.0), distance=0.6, elevations_deg=(70.0,),
                        fov_deg=30.0)[0]  # fmt: skip
    rows = []
    for category in PARTED:
        g = generate(category, seed, roots="guide", head=head)
        tiles = []
        for method in ("nearest", "bilinear", "neural"):
            dense = upsample(g.strands, texels=g.texels, method=method, head=head, upsampler=model)
            inside = inside_vertices(dense.points, head).any(1)
            label = f"{category} {method}: {int(inside.sum())} inside"
            tiles.append(_render(dense.points[~inside], cam, label, size))
        tiles.append(_std_image(model.weight_map(g.strands, texels=g.texels, head=head), size))
        rows.append(np.concatenate(tiles, 1))
    out = DOCS / "upsampler_partings.jpg"
    cv2.imwrite(str(out), np.concatenate(rows, 0), [cv2.IMWRITE_JPEG_QUALITY, 88])
    return out


SETTINGS = (
    ("no detail", RefineConfig(noise=0.0, wisps=0, stickiness=0.0)),
    ("default", RefineConfig()),
    ("messy", RefineConfig(noise=0.2, wisps=300, stickiness=0.3)),
    ("wispy", RefineConfig(noise=0.05, wisps=60, stickiness=0.8)),
)


def refine_figure(model: Upsampler, size: int = 400, category: str = "long_wavy",
                  seed: int = 1_000_000 + VALIDATION_SEEDS) -> Path:  # fmt: skip
    head = template_head()
    cam = orbit_cameras(1, size, target=(0.0, -0.05, 0.0), distance=0.85,
                        elevations_deg=(10.0,), fov_deg=30.0, seed=0)[0]  # fmt: skip
    g = generate(category, seed, roots="guide", head=head)
    dense = upsample(g.strands, texels=g.texels, method="neural", head=head, upsampler=model)
    tiles = []
    for label, cfg in SETTINGS:
        groom, _ = refine(dense, cfg, head=head)
        text = f"{label}: n {cfg.noise} w {cfg.wisps} s {cfg.stickiness}"
        tiles.append(_render(groom.points, cam, text, size))
    out = DOCS / "refine_params.jpg"
    cv2.imwrite(str(out), np.concatenate(tiles, 1), [cv2.IMWRITE_JPEG_QUALITY, 88])
    return out


def main(weights: Path | None = None, which: str = "both") -> list[Path]:
    model = Upsampler.load(weights) if weights else shipped_upsampler()
    out = [partings_figure(model)] if which in ("both", "partings") else []
    return out + ([refine_figure(model)] if which in ("both", "refine") else [])


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, help="upsampler weights (default: the shipped ones)")
    ap.add_argument("--only", choices=["both", "partings", "refine"], default="both")
    a = ap.parse_args()
    for p in main(a.weights, a.only):
        print(p)
