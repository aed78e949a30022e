"""``groomfit view`` end to end: its errors, the offline page, the live server,
and both in a real browser (headless Chromium; skipped without it)."""

from __future__ import annotations

import socket
import urllib.request

import pytest

from tests.apps.conftest import FAST, cli
from tests.browser import hair_pixels, open_page, strands_drawn, viewing, why_not

# a tiny run with its report and stage 5b (the line field and volume layers)
RUN_FLAGS = [f for f in FAST if f not in ("--no-report", "--no-grow")]


@pytest.fixture(scope="module")
def run(capture, tmp_path_factory):
    out = tmp_path_factory.mktemp("view") / "run"
    assert cli("reconstruct", capture, "-o", out, *RUN_FLAGS) == 0
    return out


def _browser():
    if reason := why_not():
        pytest.skip(f"browser test: {reason}")


def test_bad_path_port_in_use_and_unreadable_groom_each_give_one_line(run, tmp_path, capsys):
    assert cli("view", tmp_path / "nothing") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such file or folder" in err[0]
    (tmp_path / "broken.abc").write_bytes(b"\x00not alembic")
    assert cli("view", tmp_path / "broken.abc") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.abc" in err[0]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert cli("view", run, "--port", port) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"port {port}" in err[0] and "in use" in err[0]
    assert cli("view", run, "--max-strands", 0) == 2
    assert "--max-strands" in capsys.readouterr().err


def test_html_is_written_for_a_run_with_every_layer(run, tmp_path, capsys):
    from recon.viewer import load_view_scene

    scene = load_view_scene(run)
    assert scene.kind == "run" and scene.groom is not None and scene.guides is not None
    assert len(scene.views) == 6 and scene.head is not None and scene.truth is not None
    assert scene.lines is not None and scene.volume is not None  # stage 5b ran stage 1b
    # the fit's earlier stages, decoded from codes.safetensors
    assert set(scene.stages) == {"mean hairstyle", "hairstyle stage"}
    for guides in scene.stages.values():
        assert guides.ndim == 3 and guides.shape[-1] == 3 and len(guides) > 10
    assert abs(scene.stages["hairstyle stage"].mean((0, 1)) - scene.guides.mean((0, 1))).max() < 0.1
    page = tmp_path / "scene.html"
    assert cli("view", run, "--html", page, "--color", "error", "--max-strands", 300) == 0
    assert page.stat().st_size > 10_000 and "wrote" in capsys.readouterr().out
    # the report carries the same offline page
    assert (run / "report" / "scene.html").is_file()
    assert 'src="report/scene.html"' in (run / "report.html").read_text()


def test_a_run_whose_capture_moved_is_shown_without_cameras(run, tmp_path):
    import json
    import shutil

    from recon.viewer import load_view_scene

    moved = tmp_path / "run"
    moved.mkdir()
    for name in ("groom.data", "guides.usd", "head_transform.json"):
        shutil.copy(run / name, moved / name)
    metrics = json.loads((run / "metrics.json").read_text())
    (moved / "metrics.json").write_text(json.dumps(dict(metrics, capture=str(tmp_path / "gone"))))
    with pytest.warns(UserWarning, match="capture folder .* is not there"):
        scene = load_view_scene(moved)
    assert scene.views == [] and scene.groom is not None and scene.head is not None


def test_live_server_serves_the_viewer(run):
    with viewing(run, max_strands=300) as url:
        with urllib.request.urlopen(url, timeout=30) as r:
            assert r.status == 200 and b"<html" in r.read(2000).lower()


def test_the_viewer_draws_strands_in_a_real_browser_and_redensifies_them(run, tmp_path):
    _browser()

    def redensify(page) -> None:  # the Refine panel's button, as a user clicks it
        page.get_by_role("button", name="Re-densify").click()
        page.get_by_text("strands in").wait_for(timeout=120_000)

    with viewing(run, max_strands=2000) as url:
        page = open_page(url, until=strands_drawn, then=redensify)
    assert page.errors == []
    assert hair_pixels(page.image) > 0.02, "no strands drawn where the head is"


def test_the_report_3d_view_loads_without_a_server(run):
    _browser()
    page = open_page((run / "report.html").as_uri(), frame="iframe.scene", until=strands_drawn)
    assert page.errors == []
    assert hair_pixels(page.image) > 0.02, "no strands in the report's 3D view"


def test_refine_panel_redensifies_the_fitted_guides_and_exports_the_groom_shown(run):
    import json

    import numpy as np

    from prior import GroomfitError
    from prior.formats import read_curves
    from recon.viewer import load_view_scene, serve
    from recon.viewer.redensify import RefineSettings
    from recon.viewer.server import stop
    from tests.browser import free_port

    scene = load_view_scene(run)
    own = scene.refine.settings
    assert own == RefineSettings(wisps=0, stickiness=0.15, noise=0.05)  # FAST's --wisps 0
    fitted = scene.groom.copy()
    viewer = serve(scene, port=free_port(), max_strands=300)
    try:
        # the run's own settings give back its stage 4, deterministically: every
        # strand of the run's groom (matched by its root) but those stage 5b grew
        # through the line field or stage 5c fitted into the masks, and those
        # stage 5c carved away
        from scipy.spatial import cKDTree

        metrics = json.loads((run / "metrics.json").read_text())
        grown, dropped = metrics["growth"]["grown"], metrics["carve"]["dropped"]
        assert viewer.redensify(own) == len(fitted) + dropped
        dist, idx = cKDTree(scene.groom[:, 0]).query(fitted[:, 0])
        assert dist.max() < 1e-6
        same = np.abs(scene.groom[idx] - fitted).max(axis=(1, 2)) < 1e-5
        assert grown - dropped <= int((~same).sum()) <= grown + metrics["snap"]["fitted"]
        stage4 = scene.groom.copy()
        # other settings give another groom, drawn instead
        n = viewer.redensify(RefineSettings(wisps=40, stickiness=0.5, noise=0.2))
        assert n == len(scene.groom) == len(stage4)
        assert np.abs(scene.groom - stage4).max(axis=(1, 2)).min() > 0
        assert viewer.nodes["groom"].points.shape[0] == 300 * 48
        assert viewer.strands_slider.max == n  # the Strands-shown slider reaches every strand
        with pytest.raises(GroomfitError, match="noise"):
            viewer.redensify(RefineSettings(wisps=0, stickiness=0.0, noise=-1.0))
        # the export writes every strand shown; the run's own files are refused
        path = viewer.export("edited.usd")
        try:
            assert path == run / "edited.usd"
            written = read_curves(path)
            assert len(written.counts) == n
            assert np.allclose(written.points.reshape(n, -1, 3), scene.groom, atol=1e-6)
        finally:
            path.unlink()
        for name, why in (("groom.usd", "run's own file"), ("edited.txt", "cannot write")):
            with pytest.raises(GroomfitError, match=why):
                viewer.export(name)
    finally:
        stop(viewer.server)
