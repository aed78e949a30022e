"""Reconstruction metrics (recon.metrics): the protocol's definitions on hand-made
cases, the fast scorer against the brute-force reference, input checks;
per-view metrics on a rendered capture."""

import numpy as np
import pytest
import torch

from prior import GroomfitError
from prior.strands import Curves, Strands
from prior.synth import generate
from recon.metrics import (
    THRESHOLDS,
    footprint,
    footprint_radius,
    metric_keys,
    point_tangents,
    reference_scores,
    scores,
    view_metrics,
)
from tests.conftest import random_curves
from tests.recon.views_scene import curtain_scene

TAGS = ("2mm_20deg", "3mm_30deg", "4mm_40deg")
MM = 1e-3


@pytest.fixture(scope="module")
def groom() -> np.ndarray:
    """A guide-level synthetic groom, ``(N, 100, 3)`` float32 metres."""
    return generate("long_wavy", 0, roots="guide").strands.points.numpy()


def _line(n: int = 100) -> np.ndarray:
    """``(n, 3)`` points along +x, 1 mm apart."""
    return np.arange(n)[:, None] * np.array([MM, 0.0, 0.0])


def _assert_same(fast: dict, ref: dict, thresholds=THRESHOLDS) -> None:
    assert list(fast) == list(ref) == metric_keys(thresholds)
    for k in fast:
        if k == "chamfer_mm":
            assert fast[k] == pytest.approx(ref[k], rel=1e-12, abs=1e-12)
        else:
            assert fast[k] == ref[k], k  # counts of matches: exactly equal


def test_keys_and_thresholds():
    assert THRESHOLDS == ((2.0, 20.0), (3.0, 30.0), (4.0, 40.0))
    assert metric_keys()[:3] == ["precision_2mm_20deg", "recall_2mm_20deg", "f1_2mm_20deg"]
    assert metric_keys()[-1] == "chamfer_mm" and len(metric_keys()) == 10


def test_tangents_central_differences_and_undirected_ends():
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [5, 5, 5], [5, 5, 7]], dtype=np.float64)
    t = point_tangents(pts, np.array([3, 2]))
    s = np.sqrt(0.5)
    np.testing.assert_allclose(t, [[1, 0, 0], [s, s, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1]])
    # a point whose neighbours coincide has no tangent
    flat = point_tangents(np.zeros((3, 3)), np.array([3]))
    assert (flat == 0).all()
    # ragged curves: np.gradient along each curve, normalised
    c = random_curves(np.random.default_rng(0), 30, extras=False)
    t = point_tangents(c.points, c.counts)
    for i in range(len(c)):
        g = np.gradient(c.curve(i).astype(np.float64), axis=0)
        o = c.offsets[i]
        np.testing.assert_allclose(t[o : o + c.counts[i]], g / np.linalg.norm(g, axis=1)[:, None])


def test_groom_against_itself_is_perfect(groom):
    s = scores(groom, groom)
    for tag in TAGS:
        for m in ("precision", "recall", "f1"):
            assert s[f"{m}_{tag}"] == 1.0
    assert s["chamfer_mm"] == 0.0


def test_parallel_shift_of_2_5_mm():
    gt = _line()[None]
    pred = gt + np.array([0.0, 2.5 * MM, 0.0])  # perpendicular to the strand
    s = scores(pred, gt)
    for m in ("precision", "recall", "f1"):
        assert s[f"{m}_2mm_20deg"] == 0.0
        assert s[f"{m}_3mm_30deg"] == 1.0 and s[f"{m}_4mm_40deg"] == 1.0
    assert s["chamfer_mm"] == pytest.approx(2.5, rel=1e-9)
    _assert_same(s, reference_scores(pred, gt))


def test_distance_threshold_is_inclusive():
    gt = _line(10)[None]
    pred = gt + np.array([0.0, 0.0, 0.002])  # exactly 2 mm away
    s = scores(pred, gt)
    assert s["precision_2mm_20deg"] == s["recall_2mm_20deg"] == 1.0
    _assert_same(s, reference_scores(pred, gt))


def test_tangent_25_degrees_off_fails_20_passes_30():
    gt = _line(60)[None]  # along +x, 1 mm spacing
    a = np.deg2rad(25.0)
    u = np.array([np.cos(a), np.sin(a), 0.0])
    # one short straight strand through every gt point, at 25 degrees to it
    pred = gt[0][:, None, :] + np.array([-0.1, 0.0, 0.1])[None, :, None] * MM * u
    s = scores(pred, gt)
    for m in ("precision", "recall"):
        assert s[f"{m}_2mm_20deg"] == 0.0
        assert s[f"{m}_3mm_30deg"] == 1.0 and s[f"{m}_4mm_40deg"] == 1.0
    # undirected: flipping every predicted strand changes nothing
    assert scores(pred[:, ::-1], gt) == s
    _assert_same(s, reference_scores(pred, gt))


def test_shifted_dense_groom_scores_partially(groom):
    shift = np.array([2.2, 0.6, 0.0]) * MM
    pred = groom + shift.astype(np.float32)
    s = scores(pred, groom)
    assert 0.0 < s["precision_2mm_20deg"] < 1.0 and 0.0 < s["recall_2mm_20deg"] < 1.0
    assert s["precision_2mm_20deg"] < s["precision_3mm_30deg"] <= s["precision_4mm_40deg"]
    assert s["f1_3mm_30deg"] == s["f1_4mm_40deg"] == 1.0  # every point 2.28 mm from its twin
    assert s["chamfer_mm"] <= np.linalg.norm(shift) / MM + 1e-6
    # the same numbers as brute force on a few strands of it
    _assert_same(scores(pred[::25], groom[::25]), reference_scores(pred[::25], groom[::25]))


def _random_set(rng, strands: int, box: float):
    """Short random strands packed in a ``box`` mm cube: lots of close points
    with unrelated directions (the tiers beyond the nearest neighbour)."""
    out = []
    for _ in range(strands):
        n = int(rng.integers(2, 7))
        start = rng.uniform(0, box * MM, size=3)
        steps = rng.normal(0.0, 0.7 * MM, size=(n - 1, 3))
        out.append(np.concatenate([start[None], start + np.cumsum(steps, axis=0)]))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_equals_brute_force_on_random_sets(seed):
    rng = np.random.default_rng(seed)
    box = (4.0, 8.0, 15.0)[seed % 3]
    pred, gt = _random_set(rng, 120, box), _random_set(rng, 90, box)
    fast, ref = scores(pred, gt), reference_scores(pred, gt)
    _assert_same(fast, ref)
    vals = [fast[f"precision_{t}"] for t in TAGS]
    assert 0.0 < vals[0] < vals[1] <= vals[2] and vals[0] < 1.0  # a mix of hits and misses
    # float32 ragged curves from the shared helper, also with quantised points
    a, b = random_curves(rng, 40, extras=False), random_curves(rng, 30, extras=False)
    _assert_same(scores(a, b), reference_scores(a, b))
    # on a 0.25 mm grid: many points exactly at a threshold distance or angle
    pred, gt = ([np.round(s / 2.5e-4) * 2.5e-4 for s in x] for x in (pred, gt))
    _assert_same(scores(pred, gt), reference_scores(pred, gt))


def _near_duplicates(rng, groom: list, copies: int, spread: float, jitter: float) -> list:
    """``copies`` of every strand of ``groom`` sharing its root, each bent away by
    up to ``spread`` mm at the tip, plus ``jitter`` mm of noise per point (0: none):
    the crowded, nearly coincident points of a densified groom."""
    out = []
    for s in groom:
        ramp = np.linspace(0.0, 1.0, len(s))[:, None]
        for _ in range(copies):
            c = s + ramp * rng.normal(0.0, spread * MM, size=3)
            out.append(c + rng.normal(0.0, jitter * MM, size=c.shape) if jitter else c)
    return out


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(
    "thresholds", [THRESHOLDS, ((1.0, 10.0),), ((0.5, 80.0), (6.0, 3.0), (2.0, 45.0))]
)
def test_equals_brute_force_on_near_duplicate_grooms(seed, thresholds):
    # A groom of crowded near-duplicate strands against a copy of it moved by
    # about 1 mm per strand, or by 1 mm per point (which scrambles the tangents
    # among hundreds of neighbours: the case that needs the most of them).
    rng = np.random.default_rng(seed)
    base = _random_set(rng, 12, 3.0)
    gt = _near_duplicates(rng, base, 6, 0.3, 0.0)
    moved = [s + rng.normal(0.0, 1.0 * MM / np.sqrt(3), size=3) for s in gt]
    jittered = [s + rng.normal(0.0, 1.0 * MM / np.sqrt(3), size=s.shape) for s in gt]
    for pred in (moved, jittered, _near_duplicates(rng, base, 4, 0.3, 0.05)):
        _assert_same(scores(pred, gt, thresholds=thresholds),
                     reference_scores(pred, gt, thresholds=thresholds), thresholds)  # fmt: skip
    # identical points: every distance 0 (and coincident roots)
    s = scores(gt, gt, thresholds=thresholds)
    _assert_same(s, reference_scores(gt, gt, thresholds=thresholds), thresholds)
    assert s["chamfer_mm"] == 0.0


def test_match_beyond_many_nearest_neighbours():
    # 3000 gt points within 1 mm of the query point, all at 90 degrees to it,
    # and one parallel gt strand 1.9 mm away: only a search past all 3000 finds it.
    rng = np.random.default_rng(3)
    pred = [np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]) * MM]
    centres = rng.uniform(-0.4, 0.4, (1500, 3)) * MM
    crowd = [np.array([c, c + [0.0, 0.0, 0.3 * MM]]) for c in centres]
    far = np.array([[0.0, 1.9, 0.0], [1.0, 1.9, 0.0]]) * MM
    gt = [*crowd, far]
    s = scores(pred, gt)
    assert s["precision_2mm_20deg"] == 1.0
    assert scores(pred, crowd)["precision_4mm_40deg"] == 0.0
    _assert_same(s, reference_scores(pred, gt))


def test_memory_does_not_grow_with_crowding():
    # Each of 200 query points has 6000 neighbours within 1 mm and none in its
    # direction, so it must see all of them. Returned by the ball query in one
    # go, they took 170 MB here (GBs on two 150K-strand grooms 1 mm apart);
    # gathered in batches of a fixed size they take about 70 MB whatever the crowd.
    import tracemalloc

    rng = np.random.default_rng(0)
    centres = rng.uniform(-0.5, 0.5, (3000, 3)) * MM
    crowd = [np.array([c, c + [0.0, 0.0, 0.2 * MM]]) for c in centres]
    pred = [np.array([c, c + [0.2 * MM, 0.0, 0.0]]) for c in centres[:100]]
    tracemalloc.start()
    try:
        s = scores(pred, crowd, workers=1)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert s["precision_4mm_40deg"] == 0.0
    assert peak < 110e6, peak


def test_progress_counts_every_query_point(groom):
    g = groom[::5]
    pred = g + np.float32(1.5 * MM)
    calls = []
    s = scores(pred, g, progress=lambda done, total: calls.append((done, total)))
    assert s == scores(pred, g)
    total = 2 * g.shape[0] * g.shape[1]
    assert calls[-1] == (total, total) and all(t == total for _, t in calls)
    done = [d for d, _ in calls]
    assert done == sorted(set(done))  # rising
    calls.clear()
    scores(pred, g, max_points=1000, progress=lambda done, total: calls.append((done, total)))
    assert calls[-1] == (2000, 2000)


def test_strand_order_does_not_matter(groom):
    rng = np.random.default_rng(0)
    pred = groom + rng.normal(0.0, 1.0 * MM, size=(len(groom), 1, 3)).astype(np.float32)
    s = scores(pred, groom)
    s2 = scores(pred[rng.permutation(len(pred))], groom[rng.permutation(len(groom))])
    assert {k: v for k, v in s.items() if k != "chamfer_mm"} == {
        k: v for k, v in s2.items() if k != "chamfer_mm"
    }
    assert s2["chamfer_mm"] == pytest.approx(s["chamfer_mm"], rel=1e-12)


def test_subset_prediction_has_full_precision_low_recall(groom):
    s = scores(groom[::2], groom)
    for tag in TAGS:
        assert s[f"precision_{tag}"] == 1.0
        assert s[f"recall_{tag}"] < 0.9
        p, r = s[f"precision_{tag}"], s[f"recall_{tag}"]
        assert s[f"f1_{tag}"] == pytest.approx(2 * p * r / (p + r))
    swapped = scores(groom, groom[::2])
    assert swapped["recall_2mm_20deg"] == 1.0
    assert swapped["precision_2mm_20deg"] == s["recall_2mm_20deg"]


def test_input_kinds_agree(groom):
    g = groom[::10]
    base = scores(g[::2], g)
    as_curves = Curves(g[::2].reshape(-1, 3), np.full(len(g[::2]), 100))
    assert scores(as_curves, list(g)) == base
    assert scores(torch.from_numpy(g[::2]), Strands(torch.from_numpy(g))) == base


def test_max_points_is_seeded_and_close(groom):
    pred = groom + np.float32(1.5 * MM)
    full = scores(pred, groom)
    a = scores(pred, groom, max_points=5000, seed=1)
    assert a == scores(pred, groom, max_points=5000, seed=1)
    assert a != scores(pred, groom, max_points=5000, seed=2)
    for k in full:
        assert a[k] == pytest.approx(full[k], abs=0.03 if k != "chamfer_mm" else 0.1)
    assert scores(pred, groom, max_points=10**9) == full


def test_no_match_at_all():
    gt = _line(20)[None]
    pred = gt + np.array([0.0, 0.03, 0.04])  # 5 cm away, perpendicular
    s = scores(pred, gt, workers=1)
    assert all(s[k] == 0.0 for k in metric_keys()[:-1])
    assert s["chamfer_mm"] == pytest.approx(50.0, rel=1e-9)
    _assert_same(s, reference_scores(pred, gt))


@pytest.mark.parametrize(
    ("pred", "kw", "message"),
    [
        (np.zeros((0, 100, 3)), {}, "pred groom is empty"),
        (np.zeros((5, 3)), {}, "must be (N, L, 3)"),
        (np.zeros((2, 1, 3)), {}, "needs at least 2"),
        (Curves(np.zeros((3, 3)), [2, 1]), {}, "pred strand 1 has 1 point"),
        ([np.zeros((4, 2))], {}, "pred strand 0 must be (L, 3)"),
        (np.full((2, 4, 3), np.nan), {}, "8 non-finite points"),
        ("strands.ply", {}, "must be Curves"),
        (_line(5)[None], {"max_points": 0}, "max_points"),
        (_line(5)[None], {"thresholds": ((2.0, 120.0),)}, "thresholds"),
        (_line(5)[None], {"workers": 0}, "workers"),
    ],
)
def test_bad_input_is_a_one_line_error(pred, kw, message):
    with pytest.raises(GroomfitError) as e:
        scores(pred, _line(5)[None], **kw)
    assert message in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(GroomfitError, match="gt groom is empty"):
        reference_scores(_line(5)[None], [])


# --------------------------------------------------------------------------- per-view metrics


@pytest.fixture(scope="module")
def scene():
    return curtain_scene()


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
