"""The HTML report: drawing strands, the report folder."""

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from recon.metrics import view_metrics
from recon.report import draw_strands, write_report
from recon.strand_view import project_strands
from tests.recon.views_scene import curtain_scene, identity_camera, line


@pytest.fixture(scope="module")
def scene():
    return curtain_scene()


# ----------------------------------------------------------------------------- drawing


def test_draw_strands_paints_far_to_near_on_a_copy():
    cam = identity_camera()
    h = line((-0.15, 0.0, 0.5), (0.15, 0.0, 0.5))  # near: u = 32 +- 15, v = 24
    v = line((0.0, -0.3, 1.0), (0.0, 0.3, 1.0))  # far: u = 32, v = 24 +- 15
    hidden = line((0.0, 0.0, -1.0), (0.1, 0.0, -1.0))  # behind the camera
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


def _ball_field(radius=0.05, voxel=0.004):
    """A solid ball's :class:`LineField` at the origin: every voxel centre within
    ``radius`` occupied, line points on its surface, tangents along +y."""
    from recon.geometry.volume import Volume, surface_voxels
    from recon.report.line_field import LineField

    n = int(np.ceil(2 * radius / voxel)) + 3
    origin = -np.full(3, voxel * (n - 1) / 2)
    grid = origin + voxel * np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1)
    vol = Volume(np.linalg.norm(grid, axis=-1) <= radius, origin, voxel)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(400, 3))
    pts *= radius / np.linalg.norm(pts, axis=1, keepdims=True)
    tan = np.cross(pts, [0.0, 0.0, 1.0]) + 1e-9
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    hull = vol.centres(surface_voxels(vol))
    return LineField(pts, tan, hull, voxel, 0.01)


def test_line_field_picture_outlines_the_volume_and_hides_the_far_side():
    from recon.camera import orbit_cameras
    from recon.report.line_field import HULL_RGB, LINES_RGB, line_field_image

    field = _ball_field()
    cam = orbit_cameras(1, 96, target=(0.0, 0.0, 0.0), elevations_deg=(0.0,), distance=0.3)[0]
    photo = np.full((96, 96, 3), 200, np.uint8)
    rgb, shown = line_field_image(photo, cam, field, max_points=10_000)
    # what the camera sees of the ball (c . p > r^2), and nothing more than the 1 cm
    # search depth behind its front
    seen = int((field.points @ cam.center > 0.05**2).sum())
    towards = cam.center / np.linalg.norm(cam.center)
    assert seen * 0.9 < shown <= int((field.points @ towards > -0.02).sum())
    # the outline: hull-coloured pixels on a ring at the ball's projected radius
    import torch

    from recon.distortion import project

    uv, z = project(torch.zeros(1, 3, dtype=torch.float64), cam)
    r_px = float(cam.K[0, 0]) * 0.05 / float(z[0])
    v, u = np.mgrid[:96, :96]
    dist = np.hypot(u - float(uv[0, 0]), v - float(uv[0, 1]))
    hull_px = np.abs(rgb.astype(int) - HULL_RGB).sum(-1) < 60
    assert hull_px.sum() > 20 and np.abs(dist[hull_px] - r_px).max() < 3.0
    lines_px = np.abs(rgb.astype(int) - LINES_RGB).sum(-1) < 90
    assert lines_px.any() and dist[lines_px].max() < r_px + 3
    assert (rgb[dist > r_px + 4] == 70).all()  # the photo, dimmed to 0.35
    # a head in front of everything hides every point; the subset is capped
    _, hidden = line_field_image(photo, cam, field, np.zeros((96, 96), np.float32))
    assert hidden == 0
    capped, again = line_field_image(photo, cam, field, max_points=10)
    assert again == shown and lines_px.sum() > (
        np.abs(capped.astype(int) - LINES_RGB).sum(-1) < 90).sum()  # fmt: skip
    with pytest.raises(ValueError, match="photo must be"):
        line_field_image(photo[:50], cam, field)


def test_report_draws_the_line_field_when_given(scene, tmp_path):
    strands, head, views, orients = scene
    field = _ball_field()
    page = write_report(tmp_path, views=views[:2], strands=strands, orientations=orients[:2],
                        metrics={}, history={}, head_mesh=head, turntable_frames=0,
                        max_size=48, line_field=field).read_text()  # fmt: skip
    refs = _image_refs(page)
    assert len(refs) == 8 and sum("line_field" in r for r in refs) == 2
    assert "line field" in page and "line points" in page and "hair volume outline" in page


def test_summary_in_words_and_the_worst_views_flagged():
    from recon.report.summary import summary_html, worst_views

    rows = [{"view": f"v{i}", "mask_iou": 0.8, "orientation_error_deg": 10.0} for i in range(6)]
    assert worst_views(rows) == []
    rows[2]["mask_iou"] = 0.5  # 0.3 below the median
    rows[4]["orientation_error_deg"] = 30.0  # 20 deg above
    rows[5]["mask_iou"] = 0.62
    flagged = worst_views(rows)
    assert [v for v, _ in flagged] == ["v4", "v2", "v5"]  # worst first: 4x, 3x, 1.8x
    assert "orientation error 30.0°" in flagged[0][1] and "mask IoU 0.50" in flagged[1][1]
    assert worst_views(rows, most=1) == flagged[:1] and worst_views(rows[:2]) == []
    text = summary_html({"strands": 150000, "guides": 280, "seconds": 251.4,
                         "scores": {"f1_3mm_30deg": 0.5843, "chamfer_mm": 2.2},
                         "warnings": ["2 views"]}, rows)  # fmt: skip
    for part in (
        "150,000 strands from 280 guides in 251 s",
        "median orientation error 10.0°",
        "over 6 views",
        "mean mask IoU 0.72",
        "F1 0.584",
        "Warnings: 2 views",
    ):
        assert part in text, part
    assert "No summary numbers" in summary_html({}, [])


def test_report_leads_with_the_views_and_embeds_the_3d_page(scene, tmp_path):
    strands, head, views, orients = scene
    rows = view_metrics(strands, views, orients, head_mesh=head)
    rows[1]["mask_iou"] = -1.0  # view 1 stands out: flagged and shown first
    page = write_report(tmp_path, views=views, strands=strands, orientations=orients,
                        metrics={"views": rows, "strands": len(strands)}, history={},
                        turntable_frames=0, max_size=48,
                        scene="<!DOCTYPE html><title>3d</title>").read_text()  # fmt: skip
    assert page.index("<h2>Views</h2>") < page.index("<h2>3D view</h2>") < page.index(
        "<h2>Loss curves</h2>") < page.index("<h2>All numbers</h2>")  # fmt: skip
    assert page.index(f"<b>{views[1].stem}</b>") < page.index(f"<b>{views[0].stem}</b>")
    assert "&#9888; worst" in page and f"{len(strands)} strands" in page.split("<h2>")[0]
    assert (tmp_path / "report" / "scene.html").read_text().endswith("<title>3d</title>")
    assert "<details>" in page and "<script" not in page
