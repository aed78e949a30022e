"""recon.viewer: the strands as the browser gets them, the scenes read from a
groom file, a capture and a run, and the offline 3D page."""

from __future__ import annotations

import numpy as np
import pytest

from prior import GroomfitError
from recon.viewer.display import (
    COLOR_MODES,
    ERROR_SCALE_M,
    display_strands,
    point_colors,
    to_segments,
)


def _falling(n: int = 50, length: int = 100) -> np.ndarray:
    """``(n, length, 3)`` straight strands falling along -y, 10 cm long, 1 cm apart in x."""
    t = np.linspace(0, 0.1, length)
    return np.stack([np.stack([np.full(length, 0.01 * i), -t, np.zeros(length)], 1)
                     for i in range(n)]).astype(np.float32)  # fmt: skip


def test_display_strands_is_a_seeded_subset_of_fewer_points():
    s = _falling(50)
    sub, index = display_strands(s, 20, points=11)
    assert sub.shape == (20, 11, 3) and sub.dtype == np.float32
    assert np.array_equal(index, np.sort(index)) and len(set(index.tolist())) == 20
    np.testing.assert_array_equal(sub[:, 0], s[index, 0])  # roots kept
    np.testing.assert_array_equal(sub[:, -1], s[index, -1])  # and tips
    again, index2 = display_strands(s, 20, points=11)
    np.testing.assert_array_equal(index, index2)  # seeded
    whole, all_index = display_strands(s, 500, points=200)  # never more than there is
    assert whole.shape == s.shape and np.array_equal(all_index, np.arange(50))
    with pytest.raises(ValueError, match=r"\(N, L >= 2, 3\)"):
        display_strands(s[:, :1], 10)
    with pytest.raises(GroomfitError, match="max-strands"):
        display_strands(s, 0)


def test_colours_by_direction_depth_random_and_error():
    s = _falling(10, 20)
    direction = point_colors(s, "direction")
    assert direction.shape == (10, 20, 3) and direction.dtype == np.uint8
    assert (direction[..., 1] == 255).all() and (direction[..., [0, 2]] == 0).all()  # along y
    # the reversed strand has the same (undirected) colour
    np.testing.assert_array_equal(point_colors(s[:, ::-1], "direction"), direction)

    # depth: the head's distance, near (blue) to 3 cm and beyond (yellow)
    def head_distance(p):
        return -p[:, 1]  # the strands fall away from the head at y = 0

    depth = point_colors(s, "depth", head_distance=head_distance)
    assert tuple(depth[0, 0]) == (40, 60, 200) and tuple(depth[0, -1]) == (250, 220, 60)
    assert (np.diff(depth[0, :, 0].astype(int)) >= 0).all()
    no_head = point_colors(s, "depth")  # from the roots' centroid instead
    assert no_head.shape == s.shape and len(np.unique(no_head.reshape(-1, 3), axis=0)) > 2

    random = point_colors(s, "random", seed=3)
    assert (random == random[:, :1]).all()  # one colour per strand
    assert len(np.unique(random[:, 0], axis=0)) == 10
    np.testing.assert_array_equal(random, point_colors(s, "random", seed=3))

    # error: 0 on the truth (green), ERROR_SCALE_M away and beyond (red)
    off = s + np.array([0, 0, ERROR_SCALE_M * 2], np.float32)
    truth = np.concatenate([s, off + 0.5])  # the shifted copy's truth is far away
    err = point_colors(np.concatenate([s, off]), "error", truth=truth)
    assert (err[:10] == (40, 200, 60)).all()
    assert (err[10:] == (230, 40, 40)).all()  # 2 cm from the nearest truth point
    with pytest.raises(GroomfitError, match="ground truth"):
        point_colors(s, "error")
    with pytest.raises(GroomfitError, match="colour mode"):
        point_colors(s, "rainbow")
    assert set(COLOR_MODES) == {"direction", "depth", "random", "error"}


def test_segments_join_consecutive_points_with_their_colours():
    s = _falling(3, 5)
    c = np.arange(3 * 5 * 3, dtype=np.uint8).reshape(3, 5, 3)
    seg, col = to_segments(s, c)
    assert seg.shape == (12, 2, 3) and col.shape == (12, 2, 3)
    np.testing.assert_array_equal(seg[4, 0], s[1, 0])  # strand 1's first segment
    np.testing.assert_array_equal(seg[4, 1], s[1, 1])
    np.testing.assert_array_equal(col[7], c[1, 3:5])
    with pytest.raises(ValueError, match="both be"):
        to_segments(s, c[:, :4])


def test_scene_of_a_groom_file_and_bad_paths(tmp_path):
    from prior.formats import write_curves
    from prior.strands import Curves
    from recon.viewer import load_view_scene

    ragged = Curves(np.concatenate([_falling(1, 10)[0], _falling(1, 30)[0]]), np.array([10, 30]))
    write_curves(tmp_path / "g.ply", ragged)
    scene = load_view_scene(tmp_path / "g.ply")
    assert scene.kind == "groom" and scene.groom.shape == (2, 32, 3)  # resampled to one count
    assert scene.head is None and scene.views == [] and "2 strands" in scene.title
    with pytest.raises(GroomfitError, match="no such file"):
        load_view_scene(tmp_path / "missing.usd")
    (tmp_path / "bad.usd").write_text("not usd")
    with pytest.raises(GroomfitError, match="bad.usd"):
        load_view_scene(tmp_path / "bad.usd")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(GroomfitError, match="txt"):
        load_view_scene(tmp_path / "notes.txt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(GroomfitError, match="neither a run folder"):
        load_view_scene(tmp_path / "empty")


def test_scene_of_a_capture_has_its_cameras_photos_and_truth(capture):
    from recon.viewer import load_view_scene

    scene = load_view_scene(capture, max_image_size=64)
    assert scene.kind == "capture" and len(scene.views) == 6
    v = scene.views[0]
    assert v.image.shape[:2] == v.mask.shape == (64, 64) and v.camera.width == 64
    assert scene.truth is not None and scene.truth.shape[1] >= 2
    assert scene.groom is None


def test_scene_html_is_one_offline_page(capture):
    from recon.viewer import load_view_scene, scene_html

    html = scene_html(load_view_scene(capture, max_image_size=64), max_strands=200)
    assert html.lstrip().lower().startswith("<!doctype html")
    assert "__VISER_EMBED_DATA__" in html  # the scene rides in the page
    assert "ws://" not in html.split("__VISER_EMBED_DATA__")[0][-200:]
    with pytest.raises(GroomfitError, match="colour"):
        scene_html(load_view_scene(capture, max_image_size=64), color="plaid")


@pytest.mark.parametrize("saved, sigma", [({}, 0.0), ({"detail_sigma": 0.02}, 0.02)])
def test_redensify_takes_the_runs_own_densify_settings(tmp_path, saved, sigma):
    """A run's settings come back by name (the refinement's wisps too); a run
    from before the detail was kept blended whole strands (``detail_sigma`` 0)."""
    import json
    from dataclasses import asdict

    from prior.refine import RefineConfig
    from recon.viewer.redensify import Redensify

    (tmp_path / "codes.safetensors").write_bytes(b"")
    (tmp_path / "checkpoints").mkdir()
    refine = asdict(RefineConfig(wisps=7, noise=0.1))
    densify = {"upsample": "nearest", "upsample_frame": "global", "refine": refine, **saved}
    state = {"config": {"densify": densify}}
    (tmp_path / "checkpoints" / "state.json").write_text(json.dumps(state))
    d = Redensify.of_run(tmp_path, align=None).densify
    assert (d.upsample, d.upsample_frame, d.detail_sigma) == ("nearest", "global", sigma)
    assert (d.refine.wisps, d.refine.noise) == (7, 0.1)
