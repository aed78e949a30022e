"""The bundled demo capture (examples/demo_capture, made by
examples/make_demo_capture.py) loads like a user's capture, its ground truth
is consistent, and it stays small enough for git."""

import json
import re

import numpy as np
import pytest

from prior.formats import read_curves
from tests.conftest import REPO

DEMO = REPO / "examples" / "demo_capture"
VIEWS = 16
SIZE = 320
GT_STRANDS = 7905  # harolongo, every strand (README.md, gt/render.json)
BUDGET_BYTES = 4_000_000


@pytest.fixture(scope="module")
def capture():
    from recon.capture import load_capture

    return load_capture(DEMO)


def _truth() -> np.ndarray:
    return np.asarray(json.loads((DEMO / "gt" / "head_transform.json").read_text())["matrix"])


def test_demo_capture_stays_small():
    files = [p for p in DEMO.rglob("*") if p.is_file()]
    total = sum(p.stat().st_size for p in files)
    assert total < BUDGET_BYTES, f"examples/demo_capture is {total / 1e6:.1f} MB"
    assert len(files) < 60
    # only what the README's layout lists: no orientation maps, no PNG photos
    assert not (DEMO / "gt" / "orient").exists()
    assert sorted(p.name for p in (DEMO / "gt").iterdir()) == [
        "groom.ply",
        "head_transform.json",
        "render.json",
    ]
    assert sorted(p.suffix for p in (DEMO / "images").iterdir()) == [".jpg"] * VIEWS


def test_demo_capture_loads(capture):
    assert capture.source == "colmap" and not capture.auto_masks
    assert len(capture) == VIEWS
    # the reconstruction must solve the alignment itself: no head_transform.json beside images/
    assert capture.head_transform is None
    assert capture.points is not None and capture.points.shape[1] == 3
    assert len(capture.points) >= 1000 and np.isfinite(capture.points).all()
    for view in capture.views:
        cam = view.camera
        assert view.image.shape == (SIZE, SIZE, 3) and view.mask.shape == (SIZE, SIZE)
        assert cam.size == (SIZE, SIZE) and cam.name == f"{view.stem}.jpg"
        assert np.isfinite(cam.K).all() and np.isfinite(cam.R).all() and np.isfinite(cam.t).all()
        np.testing.assert_allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-6)
        assert np.linalg.det(cam.R) > 0
        fraction = view.mask.mean()
        assert 0.05 < fraction < 0.6, f"{view.stem}: hair covers {fraction:.1%} of the image"
        # the photo is not blank where the mask says hair
        assert view.image[view.mask].std() > 5


def test_demo_capture_ground_truth(capture, head):
    groom = read_curves(DEMO / "gt" / "groom.ply")
    assert len(groom) == GT_STRANDS and np.isfinite(groom.points).all()
    settings = json.loads((DEMO / "gt" / "render.json").read_text())
    assert settings["gt_strands"] == GT_STRANDS
    assert (settings["views"], settings["size"]) == (VIEWS, SIZE)
    readme = (DEMO / "README.md").read_text()
    assert re.search(rf"{GT_STRANDS:,} strands", readme)
    assert "MIT License" in readme and "Digital Salon" in readme

    m = _truth()
    assert m.shape == (4, 4) and np.isfinite(m).all()
    np.testing.assert_allclose(m[3], [0, 0, 0, 1])
    scale = np.cbrt(np.linalg.det(m[:3, :3]))
    assert 0.5 < scale < 1.5
    np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, scale**2 * np.eye(3), atol=1e-9)

    # the groom sits on the head in the capture frame: its roots lie near the
    # template head moved by the transform, and the cameras look at it
    verts = np.asarray(head.mesh.vertices) @ m[:3, :3].T + m[:3, 3]
    roots = groom.points[groom.offsets[:-1]]
    lo, hi = verts.min(0) - 0.03 * scale, verts.max(0) + 0.03 * scale
    assert ((roots > lo) & (roots < hi)).all(axis=1).mean() > 0.99
    for cam in capture.cameras:
        depth = (roots @ cam.R.T + cam.t)[:, 2]
        assert (depth > 0).all()


def test_demo_capture_alignment_recovers_truth(capture, head):
    from recon.align import align_head

    m = _truth()
    solved = align_head(points=capture.points, cameras=capture.cameras, head=head).matrix
    verts = np.asarray(head.mesh.vertices, dtype=np.float64)
    err = np.linalg.norm(
        (verts @ solved[:3, :3].T + solved[:3, 3]) - (verts @ m[:3, :3].T + m[:3, 3]), axis=1
    ) / np.cbrt(np.linalg.det(m[:3, :3]))
    assert err.mean() < 0.003 and err.max() < 0.006
