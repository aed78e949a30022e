"""The prior comparison's figure: one view with every prior's reconstruction."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from recon.bench.methods import prior_method
from recon.bench.run import run_dir, strands_100

__all__ = ["prior_figure", "prior_predictions"]


def _truth_head(capture_dir: Path):
    """The template head placed by ``gt/head_transform.json`` (a trimesh), or None."""
    transform = Path(capture_dir) / "gt" / "head_transform.json"
    if not transform.is_file():
        return None
    import trimesh

    from prior.head import template_head
    from recon.align import load_head_alignment

    head = template_head()
    alignment = load_head_alignment(transform)
    vertices = alignment.to_capture(np.asarray(head.mesh.vertices))
    return trimesh.Trimesh(vertices, head.mesh.faces, process=False)


def _tile(img: np.ndarray, label: str, size: int) -> np.ndarray:
    """``img`` shrunk to ``size`` pixels on its longer side, ``label`` written on it."""
    import cv2

    h, w = img.shape[:2]
    f = size / max(h, w)
    tile = cv2.resize(img, (round(w * f), round(h * f)), interpolation=cv2.INTER_AREA)
    cv2.putText(tile, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                cv2.LINE_AA)  # fmt: skip
    return tile


def prior_figure(
    capture_dir: Path, preds: dict, path: Path, view: int = 0, size: int = 320
) -> Path:
    """One view of the capture: the photo, the ground truth and each prior's
    reconstruction (``preds``: label -> :class:`Curves` in the capture frame)
    drawn over it (depth-coloured, the head hides what is behind it); a JPEG
    row of ``size``-pixel tiles written to ``path``, which is returned."""
    import cv2

    from prior.formats import read_curves
    from recon.capture import load_capture
    from recon.report import draw_strands
    from recon.strand_view import project_strands

    capture = load_capture(capture_dir)
    v = capture.views[min(view, len(capture.views) - 1)]
    head_mesh = _truth_head(capture_dir)
    gt = read_curves(next((Path(capture_dir) / "gt").glob("groom.*")))
    panels = [("photo", v.image)]
    for label, groom in [("ground truth", gt), *preds.items()]:
        proj = project_strands(strands_100(groom), v.camera, head_mesh)
        dim = (v.image * 0.45).astype(np.uint8)
        panels.append((label, draw_strands(dim, proj, color="depth", max_strands=6000)))
    tiles = [_tile(img, label, size) for label, img in panels]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(tiles, 1), cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 85])  # fmt: skip
    return path


def prior_predictions(scene_root: Path, scene: str, priors: list[str]) -> dict:
    """label -> the finished prediction of each prior on ``scene`` (those that exist)."""
    from prior.formats import read_curves

    out = {}
    for p in priors:
        f = run_dir(scene_root, scene, prior_method(p)) / "pred.ply"
        if f.is_file():
            out[p] = read_curves(f)
    return out
