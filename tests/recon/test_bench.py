"""recon.bench: the harness on a tiny scene (scores, usage, caching, its JSON), peak
memory, the real-groom registration, the priors table and figure, per-axis overrides."""

import json
import time
from pathlib import Path

import numpy as np
import pytest

from prior.strands import Curves
from prior.synth import generate
from recon.align import load_head_alignment
from recon.bench import (
    BenchScene,
    build_scene,
    capture_alignment,
    messiness_mm,
    peak_rss_mb,
    place_in_capture,
    register_real_groom,
    results_markdown,
    run_bench,
    run_dir,
)
from recon.metrics import metric_keys, scores
from recon.render import RenderConfig, random_similarity

TINY = RenderConfig(views=3, size=64, supersample=1)
POINTS = 20_000
"""Query points per direction of the bench's scores: the exact scores of the mean
groom's 2.6M points took ~10 s a time."""


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    """``(scene_root, results, wall seconds)`` of the ``mean`` method on a tiny bob."""
    root = tmp_path_factory.mktemp("bench")
    scene = BenchScene("tiny_bob", "bob", 2_000_000, roots=120)
    start = time.perf_counter()
    res = run_bench(root, ["mean"], None, TINY, scene_specs=(scene,), max_points=POINTS,
                    progress=False)  # fmt: skip
    return root, res, time.perf_counter() - start


def test_bench_runs_methods_in_their_own_process_and_scores(bench_run):
    from prior.formats import read_curves

    root, res, wall = bench_run
    row = res["scenes"]["tiny_bob"]["mean"]
    # the scores are those of the prediction the method's process wrote, against the truth
    work = run_dir(root, "tiny_bob", "mean")
    pred = read_curves(work / "pred.ply")
    gt = read_curves(next((root / "tiny_bob" / "gt").glob("groom.*")))
    assert {k: row[k] for k in metric_keys()} == scores(pred, gt, max_points=POINTS)
    assert row["messiness_rel_mm"] == pytest.approx(messiness_mm(pred) - messiness_mm(gt))
    assert 0 < row["chamfer_mm"] < 100  # the mean hairstyle sits on the head
    # seconds and peak memory are the worker's own, as it measured them
    usage = json.loads((work / "result.json").read_text())
    assert row["seconds"] == round(usage["seconds"], 3) and row["seconds"] < wall
    assert row["peak_rss_mb"] == round(usage["peak_rss_mb"], 3)
    assert res["methods"]["mean"] == row
    table = results_markdown(res, "# t")
    assert "| tiny_bob | mean |" in table and "| **mean** | **mean** |" in table
    # the render is cached: a second run does not re-render; with reuse it scores the
    # finished prediction again instead of rerunning the method
    stamp = root / "tiny_bob" / "images" / "view_000.png"
    before = stamp.stat().st_mtime_ns, (work / "pred.ply").stat().st_mtime_ns
    scene = BenchScene("tiny_bob", "bob", 2_000_000, roots=120)
    again = run_bench(root, ["mean"], None, TINY, scene_specs=(scene,), max_points=POINTS,
                      progress=False, reuse=True)  # fmt: skip
    assert (stamp.stat().st_mtime_ns, (work / "pred.ply").stat().st_mtime_ns) == before
    assert again == res


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads /proc/self/status")
def test_peak_rss_mb_follows_an_allocation():
    """The peak grows past the current resident size by what is touched, in MB."""

    def rss_mb() -> float:
        line = next(x for x in Path("/proc/self/status").read_text().splitlines()
                    if x.startswith("VmRSS:"))  # fmt: skip
        return int(line.split()[1]) / 1024

    now = rss_mb()
    assert peak_rss_mb() >= now
    block = np.ones(200 * 2**20 // 8)  # 200 MB, every page touched
    assert peak_rss_mb() >= now + 190
    del block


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


def test_json_output_has_the_documented_shape(bench_run):
    """``{"methods": {NAME: {METRIC: mean}}, "scenes": {SCENE: {NAME: {METRIC: value}}}}``
    of plain JSON numbers (what ``groomfit bench --json`` prints)."""
    _, res, _ = bench_run
    assert set(res) == {"methods", "scenes"} and list(res["scenes"]) == ["tiny_bob"]
    keys = set(metric_keys()) | {"seconds", "peak_rss_mb", "messiness_rel_mm"}
    for row in (res["methods"]["mean"], res["scenes"]["tiny_bob"]["mean"]):
        assert set(row) == keys
        assert all(type(v) is float and np.isfinite(v) for v in row.values()), row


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


def test_truth_is_scored_as_curves_not_as_its_stored_vertices():
    from recon.bench.run import score_run

    # straight 10 cm strands 5 mm apart, stored as 3 vertices each (5 cm apart)
    x = np.arange(20) * 0.005
    t = np.linspace(0.0, 0.1, 100)
    dense = np.stack([np.stack([np.full(100, xi), -t, np.zeros(100)], 1) for xi in x])
    sparse = dense[:, [0, 50, 99]]
    gt = Curves(sparse.reshape(-1, 3), np.full(len(x), 3))
    pred = Curves(dense.reshape(-1, 3), np.full(len(x), 100))
    assert scores(pred, gt)["precision_3mm_30deg"] < 0.2  # most points far from a vertex
    m = score_run(pred, gt, {"seconds": 1.23456}, None)
    assert m["f1_3mm_30deg"] == pytest.approx(1.0) and m["seconds"] == 1.235


def test_point_sets_travel_as_segments_and_other_grooms_are_refused():
    from prior import GroomfitError
    from recon.bench.methods import as_segments, segment_points

    rng = np.random.default_rng(3)
    pts = rng.normal(0, 0.1, (50, 3))
    tan = rng.normal(size=(50, 3))
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    seg = as_segments(pts, tan)
    assert list(seg.counts) == [2] * 50
    back_p, back_t = segment_points(seg)
    # grooms hold float32: ~1e-8 m on the ends, ~1e-5 on a 1 mm segment's direction
    np.testing.assert_allclose(back_p, pts, atol=1e-7)
    np.testing.assert_allclose(back_t, tan, atol=1e-4)
    with pytest.raises(GroomfitError, match="two-point"):
        segment_points(Curves(np.zeros((6, 3)), np.array([3, 3])))


def test_a_point_set_is_scored_for_precision_and_coverage_of_the_seen_hair(bench_run):
    """The truth's own curve samples are all right and cover what the views see;
    the same points 3 cm off are wrong; half of them cover about half."""
    from prior.formats import read_curves
    from recon.bench.methods import as_segments
    from recon.bench.run import score_point_set
    from recon.geometry.score import dense_truth
    from recon.metrics.points import point_tangents

    root, _, _ = bench_run
    capture = root / "tiny_bob"
    gt = read_curves(next((capture / "gt").glob("groom.*")))
    truth = dense_truth(gt)
    pts = np.asarray(truth.points, np.float64)
    tan = point_tangents(pts, truth.counts)
    right = score_point_set(as_segments(pts, tan), gt, capture, {"seconds": 2.0}, None)
    assert right["precision_3mm_30deg"] == 1.0 and right["covered_3mm_30deg"] == 1.0
    assert right["points"] == len(pts) and right["seconds"] == 2.0
    assert 0.1 < right["visible_fraction"] < 0.9  # three views do not see the inner layers
    off = score_point_set(as_segments(pts + [0.0, 0.0, 0.03], tan), gt, capture, {}, None)
    assert off["precision_3mm_30deg"] < 0.1, off
    strands = np.repeat(np.arange(len(truth.counts)), truth.counts)
    half = strands % 2 == 0
    some = score_point_set(as_segments(pts[half], tan[half]), gt, capture, {}, None)
    assert some["precision_3mm_30deg"] == 1.0 and 0.4 < some["covered_3mm_30deg"] < 0.8
    none = score_point_set(as_segments(pts[:0], tan[:0]), gt, capture, {}, None)
    assert none["precision_3mm_30deg"] == 0.0 and none["points"] == 0
    assert set(none) == set(right) - {"seconds"}


def test_point_set_methods_get_a_table_of_their_own():
    row = dict.fromkeys(metric_keys(), 0.5) | {"seconds": 3.0, "peak_rss_mb": 700.0}
    lines = {"points": 1200, "seconds": 60.0, "peak_rss_mb": 800.0, "visible_fraction": 0.5}
    for d, a in ((2, 20), (3, 30), (4, 40)):
        lines |= {f"precision_{d}mm_{a}deg": 0.8, f"covered_{d}mm_{a}deg": 0.3}
    res = {"scenes": {"s": {"full": row, "geometry": lines}},
           "methods": {"full": row, "geometry": lines}}  # fmt: skip
    md = results_markdown(res)
    grooms, points = md.split("line field alone")
    assert "| s | full | 0.500 |" in grooms and "geometry" not in grooms
    assert "| s | geometry | 1200 | 0.800 | 0.800 | 0.800 | 0.300 |" in points
    assert "| **mean** | **geometry** |" in points and "| full |" not in points
    only = results_markdown({"scenes": {"s": {"geometry": lines}}, "methods": {}})
    assert only.startswith("| scene | method | points | P 2mm/20°")


def test_a_scene_checks_its_fields():
    from prior import GroomfitError

    with pytest.raises(GroomfitError, match="not both"):
        BenchScene("x", "bob", groom_file="a.data", head_file="a.obj")
    with pytest.raises(GroomfitError, match="head mesh"):
        BenchScene("x", groom_file="a.data")
    with pytest.raises(GroomfitError, match="real grooms"):
        BenchScene("x", "bob", own_head=True)


def test_a_real_groom_on_its_own_head_brings_that_head_along(real_dev, tmp_path):
    """The groom's own head, registered with it, is what the views show and what
    ``gt/head.ply`` holds: the groom's roots lie on it, where the template head
    of the same registration is only near them."""
    import trimesh

    from recon.bench.run import truth_head
    from recon.bench.scenes import SCENES, scene_key

    own = {s.name: s for s in SCENES}["sintel_own_head"]
    on_template = {s.name: s for s in SCENES}["sintel"]
    cfg = RenderConfig(views=2, size=48, supersample=1)
    assert scene_key(own, cfg) != scene_key(on_template, cfg)
    capture = build_scene(own, tmp_path, cfg)
    verts, faces = truth_head(capture)
    gt = next((capture / "gt").glob("groom.*"))
    from prior.formats import read_curves

    groom = read_curves(gt)
    roots = groom.points[groom.offsets[:-1]].astype(np.float64)
    own_mesh = trimesh.Trimesh(verts, faces, process=False)
    _, d_own, _ = trimesh.proximity.closest_point(own_mesh, roots)
    assert np.median(d_own) < 0.004, np.median(d_own)  # metres: on the scalp they were made on
    (capture / "gt" / "head.ply").unlink()
    t_verts, t_faces = truth_head(capture)  # the template, where the registration put it
    _, d_template, _ = trimesh.proximity.closest_point(trimesh.Trimesh(t_verts, t_faces), roots)
    assert np.median(d_template) > np.median(d_own), (np.median(d_template), np.median(d_own))


def _without_usage(results: dict, scene: str) -> dict:
    return {m: {k: v for k, v in row.items() if k not in ("seconds", "peak_rss_mb")}
            for m, row in results["scenes"][scene].items()}  # fmt: skip


@pytest.mark.parametrize("engine", ["local", "ray"])
def test_runs_spread_over_workers_give_the_sequential_table(bench_run, engine):
    from recon.executor import available_cores, ray_available

    if engine == "ray" and not ray_available():
        pytest.skip("Ray is not installed: pip install -e '.[cluster]'")
    root, res, _ = bench_run
    scenes = (BenchScene("tiny_bob", "bob", 2_000_000, roots=120),
              BenchScene("tiny_curly", "short_curly", 2_000_001, roots=120))  # fmt: skip
    spread = run_bench(root, ["mean"], None, TINY, scene_specs=scenes, max_points=POINTS,
                       progress=False, engine=engine, workers=2 if engine == "local" else 1,
                       cpus_per_task=available_cores())  # fmt: skip
    # the same torch threads per run as the sequential runs: the same floats
    assert set(spread["scenes"]) == {"tiny_bob", "tiny_curly"}
    assert _without_usage(spread, "tiny_bob") == _without_usage(res, "tiny_bob")


def test_a_real_scene_without_real_dev_is_skipped_on_stderr(tmp_path, monkeypatch, capsys):
    """Without ``../shared/data/real-dev`` (a checkout elsewhere) a real groom's scene
    is skipped with a line on stderr, so that ``--json`` on stdout stays JSON."""
    import recon.bench.run as bench_run_module

    monkeypatch.setattr(bench_run_module, "real_dev_dir", lambda: None)
    real = BenchScene("real", groom_file="groom.ply", head_file="head.ply")
    res = run_bench(tmp_path, ["mean"], None, TINY, scene_specs=(real,), max_points=POINTS,
                    progress=False)  # fmt: skip
    out, err = capsys.readouterr()
    assert out == "" and "skipping real" in err
    assert res["scenes"] == {}
