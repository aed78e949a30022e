"""``groomfit geometry`` end to end on a tiny rendered capture."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.apps.conftest import cli
from tests.conftest import tiny_capture

FAST = ["--voxel-mm", 4, "--stride", 1]


@pytest.fixture(scope="module")
def geometry_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("geometry")
    capture = tiny_capture(root / "capture", "long_straight", 4, 1500, views=8)
    out = root / "out"
    return capture, out, cli("geometry", capture, "-o", out, "--json", *FAST)


def test_geometry_writes_lines_and_volume_better_than_random(geometry_run, capsys):
    from prior.formats import read_curves
    from recon.geometry.files import load_volume, read_lines
    from recon.metrics.points import oriented_scores, point_tangents

    capture, out, code = geometry_run
    assert code == 0
    points, tangents = read_lines(out / "geometry" / "lines.ply")
    volume, matrix = load_volume(out / "geometry" / "volume.npz")
    assert len(points) > 200 and volume.occupied.any() and matrix.shape == (4, 4)
    assert np.allclose(np.linalg.norm(tangents, axis=1), 1.0, atol=1e-5)
    # A 96 px pixel is ~5 mm here, so score at (10 mm, 30 deg): measured 0.15 against
    # 0.02 for the same points with random tangents.
    gt = read_curves(capture / "gt" / "groom.ply")
    g_tan = point_tangents(gt.points, gt.counts)
    th = ((10.0, 30.0),)
    ours = oriented_scores(points, tangents, gt.points, g_tan, thresholds=th)
    rng = np.random.default_rng(0)
    random = oriented_scores(points, rng.normal(size=points.shape), gt.points, g_tan, thresholds=th)
    key = "precision_10mm_30deg"
    assert ours[key] > 0.1 and ours[key] > 3 * random[key]


def test_geometry_json_summary_orientation_cue(geometry_run, tmp_path, capsys):
    capture, out, _ = geometry_run
    assert (
        cli("geometry", capture, "-o", tmp_path, "--json", "--depth-cue", "orientation", *FAST) == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert summary["points"] > 200 and summary["seconds"] > 0
    for key in ("covered_3mm_30deg", "precision_3mm_30deg", "visible_fraction"):
        assert 0 <= summary[key] <= 1
    assert summary["voxels"] > 0 and summary["peak_rss_mb"] > 0


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--voxel-mm", "0"], "voxel_mm"),
        (["--k", "-1"], "k must"),
        (["--min-confidence", "3"], "min_confidence"),
        (["--depth-cue", "sound"], "depth_cue"),
        (["--min-photo", "2"], "min_photo"),
        (["--patch-radius", "0"], "patch_radius"),
    ],  # fmt: skip
)
def test_geometry_bad_settings_exit_2(geometry_run, tmp_path, capsys, argv, words):
    capture, _, _ = geometry_run
    assert cli("geometry", capture, "-o", tmp_path, *argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err


def test_geometry_missing_capture_exit_2(tmp_path, capsys):
    assert cli("geometry", tmp_path / "nope", "-o", tmp_path / "out") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error" in err
