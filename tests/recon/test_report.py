"""Per-view evaluation and the HTML report: projection against a hand
computation, head occlusion, the strands' orientation image (convention,
z-buffer), drawing, per-view metrics on a rendered capture, the report folder."""

import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from recon.camera import Camera, look_at
from recon.capture import View
from recon.render import RenderConfig, make_scene, render_view
from recon.report import (
    ProjectedStrands,
    draw_strands,
    footprint,
    footprint_radius,
    project_strands,
    strand_orientation_image,
    view_metrics,
    write_report,
)


def _camera(size=64, f=80.0, eye=(0.0, 0.0, 1.0), target=(0.0, 0.0, 0.0), model="PINHOLE", dist=()):
    R, t = look_at(eye, target)
    K = [[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1]]
    return Camera("cam.png", K, R, t, size, size, model, dist)


def _identity_camera(h=49, w=65, f=50.0):
    """Camera frame = world frame: world +x is image right, +y image down; the
    principal point (32, 24) is a pixel centre."""
    K = [[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]]
    return Camera("id.png", K, np.eye(3), np.zeros(3), h, w)


def _line(p0, p1, n=100):
    return np.linspace(np.asarray(p0, float), np.asarray(p1, float), n)


# ----------------------------------------------------------------------------- projection


def test_project_matches_hand_computation():
    cam = _camera(size=64, f=80.0)  # at z = 1 looking down -z: x_cam = X, y_cam = -Y, z = 1 - Z
    pts = np.array(
        [
            [[0.0, 0.0, 0.0], [0.1, 0.05, 0.0], [0.1, 0.05, 0.5], [-0.2, -0.1, 0.2]],
            [[0.0, 0.0, 2.0], [0.0, 0.0, 1.5], [1.0, 0.0, 0.0], [0.0, -0.45, 0.0]],
        ]
    )
    proj = project_strands(pts, cam)
    X, Y, Z = pts[..., 0], pts[..., 1], pts[..., 2]
    z = 1 - Z
    u = 80 * X / z + 31.5
    v = 80 * -Y / z + 31.5
    front = z > 0
    np.testing.assert_allclose(proj.depth, z, atol=1e-6)
    np.testing.assert_allclose(proj.uv[..., 0][front], u[front], atol=1e-3)
    np.testing.assert_allclose(proj.uv[..., 1][front], v[front], atol=1e-3)
    assert proj.uv.shape == (2, 4, 2) and proj.visible.dtype == bool
    # behind the camera (z = -1, -0.5), outside the image (u = 111.5, v = 67.5): hidden
    expected = np.array([[True, True, True, True], [False, False, False, False]])
    np.testing.assert_array_equal(proj.visible, expected)


def test_project_uses_lens_distortion():
    k = 0.3
    cam = _camera(size=64, f=80.0, model="SIMPLE_RADIAL", dist=(k,))
    pts = np.array([[[0.2, 0.1, 0.0], [-0.1, 0.25, 0.2]]])
    proj = project_strands(pts, cam)
    x, y, z = pts[0, :, 0], -pts[0, :, 1], 1 - pts[0, :, 2]
    xn, yn = x / z, y / z
    r2 = xn**2 + yn**2
    np.testing.assert_allclose(proj.uv[0, :, 0], 80 * xn * (1 + k * r2) + 31.5, atol=1e-3)
    np.testing.assert_allclose(proj.uv[0, :, 1], 80 * yn * (1 + k * r2) + 31.5, atol=1e-3)


def test_head_hides_strands_behind_it():
    head = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    cam = _camera(size=64, f=80.0)
    strands = np.stack(
        [
            _line((-0.05, 0.0, -0.3), (0.05, 0.0, -0.3)),  # behind the head
            _line((-0.05, 0.0, 0.2), (0.05, 0.0, 0.2)),  # in front of it
            _line((0.3, -0.05, -0.3), (0.3, 0.05, -0.3)),  # behind, but beside it
            _line((0.0, 0.0, 0.1), (0.0, 0.0, 0.25)),  # root on the surface, facing the camera
        ]
    )
    proj = project_strands(strands, cam, head_mesh=head)
    assert not proj.visible[0].any()
    assert proj.visible[1].all()
    assert proj.visible[2].all()
    assert proj.visible[3].all()
    # without the head everything is visible
    assert project_strands(strands, cam).visible.all()
    # a strand that passes behind the head's silhouette is cut there
    cross = _line((-0.4, 0.0, -0.3), (0.4, 0.0, -0.3))[None]
    vis = project_strands(cross, cam, head_mesh=head).visible[0]
    assert vis[:20].all() and vis[-20:].all() and not vis[45:55].any()


def test_bad_strand_shapes_raise():
    cam = _camera()
    for bad in (np.zeros((10, 3)), np.zeros((2, 5, 2)), np.zeros((2, 1, 3))):
        with pytest.raises(ValueError):
            project_strands(bad, cam)
    with pytest.raises(ValueError):
        ProjectedStrands(np.zeros((2, 5, 2)), np.zeros((2, 4)), np.zeros((2, 5), bool))


# ----------------------------------------------------------------------------- orientation image


def _orient(strands, cam):
    proj = project_strands(np.asarray(strands), cam)
    return strand_orientation_image(proj, cam.height, cam.width)


def test_orientation_image_follows_the_spec_convention():
    cam = _identity_camera()  # f = 50, z = 1: 0.01 m = 0.5 px
    cases = {
        "horizontal": (_line((-0.3, 0.0, 1.0), (0.3, 0.0, 1.0)), 0.0),
        "vertical": (_line((0.0, -0.3, 1.0), (0.0, 0.3, 1.0)), np.pi / 2),
        "down-right": (_line((-0.2, -0.2, 1.0), (0.2, 0.2, 1.0)), np.pi / 4),
        "up-right": (_line((-0.2, 0.2, 1.0), (0.2, -0.2, 1.0)), 3 * np.pi / 4),
        "right-to-left": (_line((0.3, 0.1, 1.0), (-0.3, 0.1, 1.0)), 0.0),  # undirected
    }
    for name, (strand, expected) in cases.items():
        theta, cov = _orient(strand[None], cam)
        assert cov.any(), name
        assert np.isfinite(theta[cov]).all() and np.isnan(theta[~cov]).all(), name
        assert ((theta[cov] >= 0) & (theta[cov] < np.pi)).all(), name
        d = np.remainder(theta[cov] - expected, np.pi)
        err = np.degrees(np.minimum(d, np.pi - d))
        assert err.max() < 0.5, (name, err.max())
    # a 1-px line: the horizontal strand spans u = 32 +- 15 px on row 24
    theta, cov = _orient(cases["horizontal"][0][None], cam)
    rows = np.flatnonzero(cov.any(1))
    assert rows.tolist() == [24] and 30 <= cov.sum() <= 32


def test_orientation_image_near_strand_wins():
    cam = _identity_camera()
    horizontal = _line((-0.3, 0.0, 1.0), (0.3, 0.0, 1.0))
    vertical = _line((0.0, -0.3, 1.0), (0.0, 0.3, 1.0))
    for near, expected in (("horizontal", 0.0), ("vertical", np.pi / 2)):
        h = horizontal * (0.5 if near == "horizontal" else 1.0)  # same image line, nearer
        v = vertical * (0.5 if near == "vertical" else 1.0)
        for strands in (np.stack([h, v]), np.stack([v, h])):  # order does not matter
            theta, cov = _orient(strands, cam)
            assert cov[24, 32] and cov[24, 20] and cov[12, 32]  # the crossing, each strand
            assert theta[24, 32] == pytest.approx(expected, abs=1e-3), near
            assert theta[24, 20] == pytest.approx(0.0, abs=1e-3)
            assert theta[12, 32] == pytest.approx(np.pi / 2, abs=1e-3)


def test_orientation_image_skips_hidden_points():
    cam = _identity_camera()
    strand = _line((-0.3, 0.0, 1.0), (0.3, 0.0, 1.0))[None]
    proj = project_strands(strand, cam)
    visible = proj.visible.copy()
    visible[0, 50:] = False
    half = ProjectedStrands(proj.uv, proj.depth, visible)
    _, cov_all = strand_orientation_image(proj, cam.height, cam.width)
    _, cov_half = strand_orientation_image(half, cam.height, cam.width)
    cols = np.flatnonzero(cov_half.any(0))
    assert cols.max() <= 32 and abs(cov_half.sum() - cov_all.sum() / 2) <= 2
    empty = ProjectedStrands(proj.uv, proj.depth, np.zeros_like(visible))
    theta, cov = strand_orientation_image(empty, cam.height, cam.width)
    assert not cov.any() and np.isnan(theta).all()


# ----------------------------------------------------------------------------- drawing


def test_draw_strands_paints_far_to_near_on_a_copy():
    cam = _identity_camera()
    h = _line((-0.15, 0.0, 0.5), (0.15, 0.0, 0.5))  # near: u = 32 +- 15, v = 24
    v = _line((0.0, -0.3, 1.0), (0.0, 0.3, 1.0))  # far: u = 32, v = 24 +- 15
    hidden = _line((0.0, 0.0, -1.0), (0.1, 0.0, -1.0))  # behind the camera
    image = np.full((49, 65, 3), 20, np.uint8)
    colours = np.array([[255, 0, 0], [0, 0, 255], [0, 255, 0]])
    for strands, cols in (
        (np.stack([h, v, hidden]), colours),
        (np.stack([v, h, hidden]), colours[[1, 0, 2]]),
    ):
        proj = project_strands(strands, cam)
        out = draw_strands(image, proj, color=cols, thickness=3)
        assert out.dtype == np.uint8 and out.shape == image.shape
        assert (image == 20).all()  # the input is untouched
        red = (out[..., 0] > 200) & (out[..., 2] < 60)
        blue = (out[..., 2] > 200) & (out[..., 0] < 60)
        assert red[24, 32] and red[24, 20] and blue[12, 32]  # near red covers the crossing
        assert not (out[..., 1] > 100).any()  # the hidden green strand is not drawn
    # default colours, and the subset
    proj = project_strands(np.stack([h, v]), cam)
    assert (draw_strands(image, proj) != image).any()
    one = draw_strands(image, proj, max_strands=1, seed=0)
    assert 0 < (one != image).any(2).sum() < (draw_strands(image, proj) != image).any(2).sum()
    with pytest.raises(ValueError):
        draw_strands(image[..., 0], proj)
    with pytest.raises(ValueError):
        draw_strands(image, proj, color=np.zeros((5, 3)))


# ----------------------------------------------------------------------------- metrics


@pytest.fixture(scope="module")
def scene():
    """A curtain of wavy strands in front of a small head, rendered in two views,
    plus a third camera looking away from everything."""
    rng = np.random.default_rng(0)
    n = 240
    x0 = rng.uniform(-0.09, 0.09, n)
    z0 = 0.12 + rng.uniform(0, 0.02, n)
    s = np.linspace(0, 1, 100)
    phase = rng.uniform(0, 0.3, n)[:, None]  # nearly parallel waves: a coherent field
    strands = np.stack(
        [
            x0[:, None] + 0.012 * np.sin(9 * s + phase),
            0.09 - 0.2 * s + 0 * phase,
            np.broadcast_to(z0[:, None], (n, 100)),
        ],
        axis=-1,
    )
    head = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    size = 96
    cfg = RenderConfig(size=size, supersample=2, noise=0.0)
    sc = make_scene(strands, head, cfg)
    views, orients = [], []
    for i, eye in enumerate([(0.0, 0.0, 0.8), (0.25, 0.1, 0.75), (0.0, 0.0, -0.8)]):
        cam = _camera(size=size, f=150.0, eye=eye)
        cam = Camera(f"view_{i}.png", cam.K, cam.R, cam.t, size, size)
        if i < 2:
            r = render_view(sc, cam, view_seed=i)
            views.append(View(cam, r.image, r.mask, cam.stem))
            orients.append((r.orient, r.conf))
        else:  # everything behind this camera; it keeps a (non-empty) mask
            away = Camera(cam.name, cam.K, cam.R, cam.t + np.array([0.0, 0.0, -2.0]), size, size)
            views.append(View(away, views[0].image, views[0].mask, away.stem))
            orients.append(orients[0])
    return strands, head, views, orients


def test_view_metrics_agree_with_a_render_of_the_same_strands(scene):
    strands, head, views, orients = scene
    rows = view_metrics(strands, views, orients, head_mesh=head)
    assert [r["view"] for r in rows] == ["view_0", "view_1", "view_2"]
    for r in rows[:2]:
        assert r["orientation_error_deg"] < 3.0, r
        assert r["orientation_pixels"] > 1000, r
        assert r["mask_iou"] > 0.85 and r["coverage"] > 0.95 and r["precision"] > 0.85, r
    # the camera behind everything sees no strand: nothing to compare
    away = rows[2]
    assert away["orientation_error_deg"] is None and away["orientation_pixels"] == 0
    assert away["mask_iou"] == 0.0 and away["coverage"] == 0.0 and away["precision"] is None
    # orientations rotated by 90 degrees are far off
    turned = [(np.remainder(t + np.pi / 2, np.pi), c) for t, c in orients]
    rows_t = view_metrics(strands, views[:2], turned[:2], head_mesh=head)
    assert all(r["orientation_error_deg"] > 80 for r in rows_t)
    assert rows_t[0]["mask_iou"] == pytest.approx(rows[0]["mask_iou"])
    # strands moved off the hair lose their IoU
    moved = strands + np.array([0.06, 0.0, 0.0])
    off = view_metrics(moved, views[:1], orients[:1], head_mesh=head)[0]
    assert off["mask_iou"] < 0.65 and off["coverage"] < 0.8
    # a subset of the strands gives nearly the same numbers
    sub = view_metrics(strands, views[:1], orients[:1], head_mesh=head, max_strands=120)[0]
    assert sub["orientation_error_deg"] < 3.0 and sub["coverage"] > 0.9


def test_view_metrics_checks_its_inputs(scene):
    strands, head, views, orients = scene
    with pytest.raises(ValueError):
        view_metrics(strands, views, orients[:2])
    with pytest.raises(ValueError):
        view_metrics(strands[..., :2], views, orients)
    bad = [(t[:-1], c) for t, c in orients]
    with pytest.raises(ValueError):
        view_metrics(strands, views, bad)


def test_footprint_radius_scales_with_width():
    assert footprint_radius(512) == 2 and footprint_radius(1024) == 4
    assert footprint_radius(100) == 1
    cov = np.zeros((40, 512), bool)
    cov[20, 100] = True
    foot = footprint(cov)
    assert foot[20, 98] and foot[18, 100] and not foot[20, 97] and not foot[17, 100]


# ----------------------------------------------------------------------------- report


def _image_refs(page: str) -> list[str]:
    return re.findall(r'<img src="([^"]+)"', page)


def test_write_report(scene, tmp_path):
    strands, head, views, orients = scene
    rows = view_metrics(strands, views, orients, head_mesh=head)
    metrics = {
        "views": rows,
        "f1_3mm_30deg": float("nan"),
        "seconds": 12.5,
        "device": "cpu",
        "stages": {"hairstyle": {"seconds": 3.25, "loss": 0.5}, "strands": {"seconds": 9.0}},
        "config": {"preset": "fast", "iterations": [100, 200]},
    }
    history = {"hairstyle": list(10 * np.exp(-np.arange(60) / 10)), "strands": [0.2, 0.1, np.nan]}
    out = tmp_path / "run"
    page_path = write_report(
        out,
        views=views,
        strands=strands,
        orientations=orients,
        metrics=metrics,
        history=history,
        head_mesh=head,
        turntable_frames=4,
        max_size=64,
    )
    assert page_path == out / "report.html"
    page = page_path.read_text()
    refs = _image_refs(page)
    for view in views:
        mine = [r for r in refs if view.stem in r]
        assert len(mine) == 3, (view.stem, mine)
    assert sum("turntable" in r for r in refs) == 4
    for ref in refs:
        assert not ref.startswith(("/", "http")) and (out / ref).is_file(), ref
        img = cv2.imread(str(out / ref))
        assert img is not None and max(img.shape[:2]) <= 64
    assert sorted(p.name for p in (out / "report").iterdir()) == sorted(Path(r).name for r in refs)
    # curves: one polyline per stage, log scale for a 10^3 span, axis labels
    assert page.count("<svg") == 1 and page.count("<polyline") == 2
    assert "log scale" in page and "iteration" in page
    # tables: per-view rows, the NaN, nested dicts
    assert "view_2" in page and "mask IoU" in page and "12.5" in page
    assert re.search(r"f1_3mm_30deg</td><td>–", page)
    assert "<th>seconds</th>" in page and "3.25" in page and "config.preset" in page
    # self-contained
    assert "<script" not in page and "<link" not in page and 'src="http' not in page
    # rewrite: empty history, no head, no turntable, fewer views; old files go away
    write_report(
        out,
        views=views[:1],
        strands=strands,
        orientations=orients[:1],
        metrics={"seconds": float("nan")},
        history={},
        turntable_frames=0,
        max_size=48,
    )
    page = page_path.read_text()
    assert "<svg" not in page and "no loss history" in page
    refs = _image_refs(page)
    assert len(refs) == 3 and all((out / r).is_file() for r in refs)
    assert len(list((out / "report").iterdir())) == 3
    assert sorted(p.name for p in out.iterdir()) == ["report", "report.html"]  # no temp left


def test_write_report_linear_scale_and_bad_inputs(scene, tmp_path):
    strands, _, views, orients = scene
    kw = dict(strands=strands, metrics={}, turntable_frames=1, max_size=32)
    page = write_report(
        tmp_path, views=views[:1], orientations=orients[:1], history={"fit": [3.0, 2.5, 2.0]}, **kw
    ).read_text()
    assert page.count("<polyline") == 1 and "log scale" not in page
    # no strands at all (e.g. everything was removed): still a report, no turntable
    page = write_report(
        tmp_path,
        views=views[:1],
        orientations=orients[:1],
        history={},
        **(kw | {"strands": strands[:0]}),
    ).read_text()
    assert len(_image_refs(page)) == 3 and "no turntable" in page
    with pytest.raises(ValueError):
        write_report(tmp_path / "x", views=views, orientations=orients[:1], history={}, **kw)
    with pytest.raises(ValueError):
        write_report(
            tmp_path / "x", views=views[:1], orientations=orients[:1], history={},
            **(kw | {"strands": strands[0]}),
        )  # fmt: skip
    assert not (tmp_path / "x" / "report.html").exists()
