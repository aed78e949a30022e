"""The benchmark harness on a tiny scene, and the real-groom registration."""

import json

import numpy as np

from apps.cli import main
from prior.strands import Curves
from prior.synth import generate
from recon.align import load_head_alignment
from recon.bench import (
    BenchScene,
    build_scene,
    capture_alignment,
    place_in_capture,
    register_real_groom,
    results_markdown,
    run_bench,
)
from recon.metrics import metric_keys
from recon.render import RenderConfig, random_similarity


def test_bench_runs_methods_in_their_own_process_and_scores(tmp_path):
    scene = BenchScene("tiny_bob", "bob", 2_000_000, roots=120)
    cfg = RenderConfig(views=3, size=64, supersample=1)
    res = run_bench(tmp_path, ["mean"], None, cfg, scene_specs=(scene,), progress=False)
    row = res["scenes"]["tiny_bob"]["mean"]
    for key in metric_keys()[:-1]:  # the rates; chamfer_mm is last
        assert 0.0 <= row[key] <= 1.0, key
    assert 0 < row["chamfer_mm"] < 100  # the mean hairstyle sits on the head
    assert row["seconds"] > 0 and row["peak_rss_mb"] > 50
    assert res["methods"]["mean"] == row
    table = results_markdown(res, "# t")
    assert "| tiny_bob | mean |" in table and "| **mean** | **mean** |" in table
    # the render is cached: a second run does not re-render
    stamp = tmp_path / "tiny_bob" / "images" / "view_000.png"
    before = stamp.stat().st_mtime_ns
    run_bench(tmp_path, ["mean"], None, cfg, scene_specs=(scene,), progress=False)
    assert stamp.stat().st_mtime_ns == before


def test_real_groom_registration_recovers_a_known_similarity(head):
    groom = generate("bob", 1, roots=200).strands.to_curves()
    frame = random_similarity(5)
    mesh = head.mesh.copy()
    mesh.apply_transform(frame)
    moved = Curves(groom.points @ frame[:3, :3].T + frame[:3, 3], groom.counts)
    back, matrix = register_real_groom(moved, mesh)
    err_mm = np.abs(back.points - groom.points).max() * 1000
    assert err_mm < 3.0, err_mm
    np.testing.assert_allclose(matrix, frame, atol=5e-3)


def test_bench_cli_lists_and_rejects_unknown_names(tmp_path, capsys):
    assert main(["bench", "--list"]) == 0
    out = capsys.readouterr().out
    assert "harolongo" in out and "retrieval" in out
    assert main(["bench", "--methods", "nope", "--scene-dir", str(tmp_path)]) == 2
    assert "unknown method" in capsys.readouterr().err
    assert main(["bench", "--scenes", "nope", "--scene-dir", str(tmp_path)]) == 2
    assert "unknown scene" in capsys.readouterr().err
    assert main(["bench", "--priors", "nope", "--scene-dir", str(tmp_path)]) == 2
    assert "unknown prior(s) nope" in capsys.readouterr().err
    assert main(["bench", "--priors", "all", "--methods", "full"]) == 2
    assert "exclude" in capsys.readouterr().err
    assert main(["bench", "--methods", "prior:nope", "--scene-dir", str(tmp_path)]) == 2
    assert "unknown method" in capsys.readouterr().err


def test_priors_are_methods_and_get_a_table_and_figure(tmp_path):
    from prior.formats import read_curves
    from recon.bench import method_names, prior_figure, prior_method, priors_markdown

    assert prior_method("groomgen") == "full" and prior_method("none") == "points"
    assert "prior:freq-pca" in method_names() and "prior:groomgen" not in method_names()
    scene = BenchScene("tiny", "crew", 2_000_001, roots=60)
    capture = build_scene(scene, tmp_path, RenderConfig(views=2, size=48, supersample=1))
    gt = read_curves(capture / "gt" / "groom.ply")
    path = prior_figure(capture, {"a": gt, "b": gt}, tmp_path / "fig.jpg", size=64)
    import cv2

    img = cv2.imread(str(path))
    assert img.shape[1] == 4 * 64  # photo, truth, a, b
    row = {k: 0.5 for k in ("f1_2mm_20deg", "f1_3mm_30deg", "f1_4mm_40deg", "chamfer_mm",
                            "messiness_rel_mm", "seconds")}  # fmt: skip
    res = {"methods": {"full": row, "prior:freq-pca": dict(row, f1_3mm_30deg=0.25)},
           "scenes": {"tiny": {"full": row}}}  # fmt: skip
    held = {"groomgen": {"hairstyle_pos_err_mm": 9.7, "hairstyle_loc_err_mm": 0.9,
                         "baldness_iou": 0.99, "messiness_rel_mm": -0.9, "grooms": 270}}  # fmt: skip
    md = priors_markdown(res, ["groomgen", "freq-pca"], "# T", held, {"tiny": "priors/tiny.jpg"})
    assert "| **groomgen** | 0.500 | 0.500 |" in md and "| **freq-pca** | 0.500 | 0.250 |" in md
    assert "| tiny / groomgen |" in md and "tiny / freq-pca" not in md  # no run there
    assert "| groomgen | 9.70 |" in md and "![tiny](priors/tiny.jpg)" in md


def test_json_output_has_the_documented_shape(tmp_path, capsys):
    scene = BenchScene("tiny", "crew", 2_000_001, roots=60)
    cfg = RenderConfig(views=2, size=48, supersample=1)
    res = run_bench(tmp_path, ["mean"], None, cfg, scene_specs=(scene,), progress=False)
    text = json.dumps(res)
    back = json.loads(text)
    assert set(back) == {"methods", "scenes"}
    assert set(back["methods"]["mean"]) == set(metric_keys()) | {
        "seconds", "peak_rss_mb", "messiness_rel_mm"}  # fmt: skip


def test_a_per_axis_scale_override_places_grooms_as_the_fit_does(tmp_path):
    """The benchmark's methods read ``head_transform.json`` with the fit's reader
    (:func:`recon.align.load_head_alignment`), per-axis scale included."""
    scene = BenchScene("tiny", "crew", 2_000_001, roots=60)
    capture = build_scene(scene, tmp_path, RenderConfig(views=2, size=48, supersample=1))
    data = json.loads((capture / "gt" / "head_transform.json").read_text())
    data["per_axis_scale"] = [1.1, 0.9, 1.05]
    (capture / "head_transform.json").write_text(json.dumps(data))
    _, alignment = capture_alignment(capture)
    strands = generate("bob", 1, roots=50).strands.points.numpy()
    placed = place_in_capture(strands, alignment).points
    fit = load_head_alignment(capture / "head_transform.json").to_capture(strands.reshape(-1, 3))
    np.testing.assert_array_equal(placed, fit.astype(placed.dtype))
    m = np.asarray(data["matrix"])
    without = strands.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    assert np.abs(placed - without).max() > 1e-3  # the per-axis scale moved them
