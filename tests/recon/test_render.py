"""Synthetic capture renderer: ground-truth orientation against geometry,
visibility, the capture folder."""

import json

import numpy as np
import pycolmap
import pytest
import trimesh

from prior import GroomfitError
from prior.formats import read_curves, write_curves
from prior.strands import Curves
from prior.synth import generate
from recon.render import (
    RenderConfig,
    make_scene,
    random_similarity,
    render_capture,
    render_view,
)
from tests.recon.views_scene import front_camera, pinhole_project


def _plane_strands(angle: float, n: int = 200, z: float = 0.15) -> Curves:
    """Straight strands in the plane z = const, along (cos a, sin a, 0)."""
    rng = np.random.default_rng(1)
    d = np.array([np.cos(angle), np.sin(angle), 0.0])
    start = rng.uniform(-0.06, 0.06, size=(n, 3)) - 0.03 * d
    start[:, 2] = z
    pts = start[:, None] + d * np.linspace(0, 0.06, 20)[None, :, None]
    return Curves(pts.reshape(-1, 3), np.full(n, 20))


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 90.0, 135.0])
def test_ground_truth_orientation_is_the_projected_strand_direction(angle_deg):
    head = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    a = np.radians(angle_deg)
    from prior.strands import Strands

    strands = Strands.from_curves(_plane_strands(a)).points
    scene = make_scene(strands, head, RenderConfig(supersample=2))
    view = render_view(scene, front_camera(96))
    # world +y is image up, so the image angle is atan2(-sin a, cos a) mod pi
    want = np.mod(np.arctan2(-np.sin(a), np.cos(a)), np.pi)
    got = view.orient[np.isfinite(view.orient)]
    assert got.size > 500
    err = np.degrees(np.abs(np.angle(np.exp(2j * (got - want))) / 2))
    assert np.median(err) < 1.0 and np.percentile(err, 95) < 3.0
    assert view.mask.sum() > 0.5 * np.isfinite(view.orient).sum()
    assert np.all(
        (view.orient[np.isfinite(view.orient)] >= 0)
        & (view.orient[np.isfinite(view.orient)] < np.pi)
    )


def test_head_hides_hair_behind_it_and_hair_hides_the_head():
    head = trimesh.creation.icosphere(subdivisions=3, radius=0.08)
    from prior.strands import Strands

    behind = Strands.from_curves(_plane_strands(0.3, z=-0.12)).points
    front = Strands.from_curves(_plane_strands(0.3, z=0.12)).points
    cam = front_camera(64)
    hidden = render_view(make_scene(behind * 0.5, head), cam)  # small enough to hide
    assert hidden.mask.sum() == 0 and np.isnan(hidden.orient).all()
    shown = render_view(make_scene(front, head), cam)
    assert shown.mask.sum() > 200
    # where hair covers the head, the pixels are the hair's, not the skin's
    over_head = shown.mask & (hidden.image.astype(int).sum(-1) != shown.image.astype(int).sum(-1))
    assert over_head.sum() > 100
    skin = hidden.image[over_head].astype(float)
    hair = shown.image[over_head].astype(float)
    assert np.abs(skin - hair).mean() > 20
    # hair is redder relative to blue than the skin under it (albedo ratio 3.6 vs 1.9)
    assert (hair[:, 0] / (hair[:, 2] + 1)).mean() > (skin[:, 0] / (skin[:, 2] + 1)).mean()


def test_render_capture_writes_a_capture_colmap_reads(tmp_path):
    groom = generate("bob", 0, roots="guide").strands.to_curves()
    src = tmp_path / "groom.data"
    write_curves(src, groom, "m")
    cfg = RenderConfig(views=3, size=48, supersample=1)
    frame = random_similarity(3)
    cams = render_capture(src, tmp_path / "cap", cfg, frame=frame)
    cap = tmp_path / "cap"
    stems = [c.stem for c in cams]
    for s in stems:
        for path in (f"images/{s}.png", f"masks/{s}.png", f"gt/orient/{s}_orient.npy",
                     f"gt/orient/{s}_conf.npy"):  # fmt: skip
            assert (cap / path).is_file(), path
    rec = pycolmap.Reconstruction(str(cap / "sparse" / "0"))
    assert rec.num_reg_images() == 3 and rec.num_points3D() > 100
    m = np.array(json.loads((cap / "gt" / "head_transform.json").read_text())["matrix"])
    np.testing.assert_allclose(m, frame)
    # the ground truth lives in the capture frame: its roots project inside the hair mask
    import cv2

    gt = read_curves(cap / "gt" / "groom.ply")
    np.testing.assert_allclose(gt.points, groom.points @ frame[:3, :3].T + frame[:3, 3], atol=1e-5)
    image = next(iter(rec.images.values()))
    cam = next(c for c in cams if c.name == image.name)
    mask = cv2.imread(str(cap / "masks" / f"{cam.stem}.png"), cv2.IMREAD_GRAYSCALE) > 127
    uv = pinhole_project(gt.points.astype(np.float64), cam)[:, :2].round().astype(int)
    ok = (uv >= 0).all(1) & (uv < 48).all(1)
    assert mask[uv[ok, 1], uv[ok, 0]].mean() > 0.5
    # same settings, same bytes
    render_capture(src, tmp_path / "again", cfg, frame=frame)
    for s in stems:
        assert (cap / f"images/{s}.png").read_bytes() == (
            tmp_path / "again" / f"images/{s}.png"
        ).read_bytes()


def test_render_rejects_bad_frames_and_grooms(tmp_path):
    groom = generate("buzz", 0, roots=20).strands.to_curves()
    with pytest.raises(GroomfitError, match="similarity"):
        render_capture(
            groom, tmp_path / "c", RenderConfig(views=1, size=16), frame=np.diag([1, 2, 1, 1.0])
        )
    bad = Curves(np.full((4, 3), np.nan), [2, 2])
    with pytest.raises(GroomfitError, match="non-finite"):
        render_capture(bad, tmp_path / "c", RenderConfig(views=1, size=16))
    # a real capture's photos are never replaced
    photos = tmp_path / "real" / "images"
    photos.mkdir(parents=True)
    (photos / "IMG_0001.jpg").write_bytes(b"precious")
    with pytest.raises(GroomfitError, match="did not write"):
        render_capture(groom, tmp_path / "real", RenderConfig(views=1, size=16))
    assert (photos / "IMG_0001.jpg").read_bytes() == b"precious"
