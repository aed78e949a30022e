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
