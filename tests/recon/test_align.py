"""Head alignment (recon/align/): recovering a known template -> capture
transform from SfM-like points, silhouettes and landmarks; the override file;
bad input.

Errors are measured as in the reports: template vertices mapped by the true
and by the estimated transform, distance divided by the true scale (so mm in
the template's metric), max over all vertices (the unobserved back of the head
included); rotation error is the angle of ``R_true^T R_est``.
"""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest
import torch
import trimesh

from prior import GroomfitError
from prior.head import above_hairline
from recon.align import (
    LANDMARK_NAMES,
    HeadAlignment,
    align_head,
    align_once,
    load_head_alignment,
    load_head_transform,
    save_head_transform,
    template_landmarks,
    up_from_cameras,
)
from recon.camera import orbit_cameras


def _rotation(axis, deg) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))[0]


def _random_similarity(rng) -> tuple[np.ndarray, float, np.ndarray]:
    """+-20 degrees about a random axis, +-30 % scale, +-10 cm translation."""
    R = _rotation(rng.normal(size=3), rng.uniform(-20, 20))
    return R, float(rng.uniform(0.7, 1.3)), rng.uniform(-0.1, 0.1, size=3)


def _matrix(R, s, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = s * R
    m[:3, 3] = t
    return m


def _sfm_points(head, rng, R, s, t, D=(1.0, 1.0, 1.0), n=1500, hair=0.2, junk=0.02):
    """SfM-like points in the capture frame: the face and sides below the
    hairline (not the neck far down), Gaussian noise 1 mm x scale, a fraction
    ``hair`` of outliers on a shell 1-3 cm outside the scalp, and a fraction
    ``junk`` of uniform outliers in the head's bounding box (some inside)."""
    pts, face = trimesh.sample.sample_surface(head.mesh, 30000, seed=int(rng.integers(1 << 30)))
    visible = ~above_hairline(head.shape, pts) & (pts[:, 2] > -0.02) & (pts[:, 1] > -0.16)
    good = pts[visible][rng.choice(int(visible.sum()), n, replace=False)]
    scalp = above_hairline(head.shape, pts)
    k = int(n * hair / (1 - hair - junk))
    pick = rng.choice(int(scalp.sum()), k, replace=False)
    normals = head.mesh.face_normals[face[scalp]][pick]
    shell = pts[scalp][pick] + normals * rng.uniform(0.01, 0.03, size=(k, 1))
    lo, hi = head.mesh.bounds
    box = rng.uniform(lo, hi, size=(int(n * junk / (1 - hair - junk)), 3))
    p = np.concatenate([good, shell, box]) * np.asarray(D)
    return s * p @ R.T + t + rng.normal(0.0, 0.001 * s, size=p.shape)


def _errors(
    head, alignment: HeadAlignment, R, s, t, D=(1.0, 1.0, 1.0)
) -> tuple[float, float, float]:
    """(max mm, rms mm, rotation degrees) of ``alignment`` against the truth."""
    v = head.mesh.vertices
    true = s * (v * np.asarray(D)) @ R.T + t
    d = np.linalg.norm(alignment.to_capture(v) - true, axis=1) / s * 1000.0
    c = (np.trace(R.T @ alignment.rotation) - 1.0) / 2.0
    return float(d.max()), float(np.sqrt((d * d).mean())), float(np.degrees(np.arccos(min(c, 1))))


def _render_masks(vertices, faces, cameras, supersample: int = 4) -> list[np.ndarray]:
    """Binary masks of a mesh (capture frame) seen by ``cameras``: front-facing
    triangles filled at ``supersample`` x resolution, area-averaged, > 50 %."""
    masks = []
    for c in cameras:
        cam = vertices @ c.R.T + c.t
        uv = cam[:, :2] / cam[:, 2:3] @ c.K[:2, :2].T + c.K[:2, 2]
        tri = uv[faces]
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        front = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0  # image y is down
        px = np.round(((tri[front] + 0.5) * supersample - 0.5) * 16).astype(np.int32)
        m = np.zeros((c.height * supersample, c.width * supersample), np.uint8)
        for p in px:
            cv2.fillConvexPoly(m, p, 255, lineType=cv2.LINE_8, shift=4)
        small = cv2.resize(m, (c.width, c.height), interpolation=cv2.INTER_AREA)
        masks.append(small > 127)
    return masks


def _hair_shell(head, thickness=0.015) -> np.ndarray:
    """Template vertices pushed out along the normals above the hairline."""
    v = head.mesh.vertices
    hair = above_hairline(head.shape, v)
    return v + head.mesh.vertex_normals * (thickness * hair)[:, None]


# --------------------------------------------------------------------------- points


@pytest.mark.parametrize("seed", range(5))
def test_points_recover_a_random_similarity(head, seed):
    rng = np.random.default_rng(seed)
    R, s, t = _random_similarity(rng)
    points = _sfm_points(head, rng, R, s, t)
    alignment = align_head(points, seed=seed, head=head)
    worst, rms, deg = _errors(head, alignment, R, s, t)
    assert worst < 3.0 and rms < 1.5 and deg < 1.0, (worst, rms, deg)
    assert alignment.method == "points/search"
    assert alignment.scale == pytest.approx(s, rel=0.01)
    np.testing.assert_array_equal(alignment.per_axis_scale, np.ones(3))


@pytest.mark.parametrize("use_cameras", [False, True])
def test_points_in_an_arbitrary_sfm_frame(head, use_cameras):
    """Any rotation, scale 0.3-3 and a far-off origin; the search covers all
    orientations, or the yaws about the cameras' up when cameras are given."""
    rng = np.random.default_rng(11 + use_cameras)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    s, t = float(rng.uniform(0.3, 3.0)), rng.uniform(-5.0, 5.0, size=3)
    points = _sfm_points(head, rng, R, s, t)
    cameras = None
    if use_cameras:
        cameras = [c.transformed(_matrix(R, s, t)) for c in orbit_cameras(12, 64)]
        np.testing.assert_allclose(up_from_cameras(cameras), R[:, 1], atol=1e-9)
    alignment = align_head(points, cameras=cameras, head=head)
    worst, rms, deg = _errors(head, alignment, R, s, t)
    assert worst < 3.0 and deg < 1.0, (worst, rms, deg)


def test_per_axis_scale_recovers_a_wider_head(head):
    rng = np.random.default_rng(5)
    R, s, t = _random_similarity(rng)
    D = np.array([1.08, 1.0, 1.0])  # 8 % wider
    points = _sfm_points(head, rng, R, s, t, D=D)
    similarity = align_head(points, head=head)
    alignment = align_head(points, per_axis_scale=True, head=head)
    sx, sy, sz = alignment.per_axis_scale
    assert sx * sy * sz == pytest.approx(1.0, abs=1e-9)
    assert sx / sy == pytest.approx(1.08, abs=0.01)
    assert sy / sz == pytest.approx(1.0, abs=0.01)
    worst, rms, deg = _errors(head, alignment, R, s, t, D)
    assert worst < 3.0 and deg < 1.0, (worst, rms, deg)
    assert _errors(head, similarity, R, s, t, D)[0] > 10.0  # a similarity cannot fit it


# --------------------------------------------------------------------------- landmarks


def test_template_landmarks_follow_the_head_frame(head):
    lm = template_landmarks(head)
    assert set(lm) == set(LANDMARK_NAMES)
    v = head.mesh.vertices
    assert lm["nose_tip"][2] == pytest.approx(v[:, 2].max())
    assert lm["left_ear"][0] > 0.07 and lm["right_ear"][0] < -0.07  # +x is the subject's left
    np.testing.assert_allclose(lm["left_ear"] * [-1, 1, 1], lm["right_ear"], atol=1e-9)
    assert abs(lm["left_ear"][1]) < 0.02  # the origin lies between the ears
    assert lm["chin"][1] < lm["nose_tip"][1] - 0.05 and lm["chin"][2] > 0.05
    for p in lm.values():  # on the surface
        assert abs(float(head.sdf.reference(torch.tensor(p)[None]))) < 2e-3


def test_landmarks_alone(head):
    rng = np.random.default_rng(3)
    R, s, t = _random_similarity(rng)
    exact = {k: s * R @ p + t for k, p in template_landmarks(head).items()}
    alignment = align_head(landmarks=exact, head=head)
    assert alignment.method == "landmarks/umeyama"
    assert _errors(head, alignment, R, s, t)[0] < 1e-6
    noisy = {k: p + rng.normal(0.0, 0.002 * s, size=3) for k, p in exact.items()}  # 2 mm clicks
    worst, rms, deg = _errors(head, align_head(landmarks=noisy, head=head), R, s, t)
    assert rms < 6.0 and deg < 3.0, (worst, rms, deg)


def test_landmarks_with_points(head):
    rng = np.random.default_rng(4)
    R, s, t = _random_similarity(rng)
    points = _sfm_points(head, rng, R, s, t)
    lm = {
        k: s * R @ p + t + rng.normal(0.0, 0.003 * s, 3)
        for k, p in template_landmarks(head).items()
    }
    lm.pop("chin")  # three are enough
    alignment = align_head(points, landmarks=lm, head=head)
    assert alignment.method == "points+landmarks/umeyama"
    worst, rms, deg = _errors(head, alignment, R, s, t)
    assert worst < 3.0 and deg < 1.0, (worst, rms, deg)


# --------------------------------------------------------------------------- silhouettes


def _silhouette_scene(head, seed, views=6, size=160):
    rng = np.random.default_rng(seed)
    R, s, t = _random_similarity(rng)
    cameras = [c.transformed(_matrix(R, s, t)) for c in orbit_cameras(views, size, seed=seed)]
    return rng, R, s, t, cameras


def test_silhouettes_alone(head):
    rng, R, s, t, cameras = _silhouette_scene(head, 0)
    masks = _render_masks(s * head.mesh.vertices @ R.T + t, head.mesh.faces, cameras)
    alignment = align_head(masks=masks, cameras=cameras, head=head)
    assert alignment.method == "silhouettes/search"
    worst, rms, deg = _errors(head, alignment, R, s, t)
    assert worst < 3.0 and deg < 1.0, (worst, rms, deg)


def _hairy_scene(head, seed):
    """Foreground masks of the head + a 1.5 cm hair shell, and hair masks (the
    shell's pixels plus whatever of the foreground is not bare head)."""
    rng, R, s, t, cameras = _silhouette_scene(head, seed)
    faces = head.mesh.faces
    shell = s * _hair_shell(head) @ R.T + t
    bare = _render_masks(s * head.mesh.vertices @ R.T + t, faces, cameras)
    masks = [a | b for a, b in zip(_render_masks(shell, faces, cameras), bare, strict=True)]
    hairy = above_hairline(head.shape, head.mesh.vertices)[faces].any(axis=1)
    over = _render_masks(shell, faces[hairy], cameras)
    hair = [h | (m & ~b) for h, m, b in zip(over, masks, bare, strict=True)]
    return rng, R, s, t, cameras, masks, hair


def test_silhouettes_with_hair_masks(head):
    """Hair masks keep the outline ("reach") term off the hair."""
    _, R, s, t, cameras, masks, hair = _hairy_scene(head, 1)
    alignment = align_head(masks=masks, cameras=cameras, hair_masks=hair, head=head)
    worst, rms, deg = _errors(head, alignment, R, s, t)
    assert worst < 4.0 and deg < 1.5, (worst, rms, deg)


def test_points_with_hairy_silhouettes(head):
    """With points, silhouettes only add containment (head inside the
    foreground), which hair cannot bias: 300 points + hairy masks stay exact."""
    rng, R, s, t, cameras, masks, _ = _hairy_scene(head, 2)
    points = _sfm_points(head, rng, R, s, t, n=300)
    alignment = align_head(points, masks=masks, cameras=cameras, head=head)
    assert alignment.method == "points+silhouettes/search"
    worst, rms, deg = _errors(head, alignment, R, s, t)
    assert worst < 3.0 and deg < 1.0, (worst, rms, deg)


# --------------------------------------------------------------------------- override file


def test_override_file_round_trip(head, tmp_path):
    R = _rotation([0.3, 1.0, -0.2], 37.0)
    a = HeadAlignment(
        _matrix(R, 2.5, np.array([0.1, -3.0, 7.0])), 2.5, np.array([1.05, 0.97, 0.98])
    )
    path = tmp_path / "head.json"
    save_head_transform(path, a)
    b = load_head_alignment(path)
    np.testing.assert_allclose(b.matrix, a.matrix, rtol=1e-15)
    np.testing.assert_allclose(b.per_axis_scale, a.per_axis_scale, rtol=1e-15)
    assert b.scale == pytest.approx(2.5) and b.method == "override"
    np.testing.assert_allclose(load_head_transform(path), a.affine)
    v = head.mesh.vertices[:50]
    homogeneous = np.c_[v, np.ones(len(v))] @ load_head_transform(path).T
    np.testing.assert_allclose(homogeneous[:, :3], a.to_capture(v))
    np.testing.assert_allclose(a.to_template(a.to_capture(v)), v, atol=1e-12)
    # per_axis_scale is optional in the file
    path.write_text(json.dumps({"matrix": a.matrix.tolist()}))
    np.testing.assert_allclose(load_head_transform(path), a.matrix)


def test_head_frame_cameras_see_the_template_where_capture_cameras_see_the_head(head):
    R, s, t = _rotation([1.0, 2.0, 0.5], 25.0), 3.0, np.array([1.0, 2.0, -4.0])
    a = HeadAlignment(_matrix(R, s, t), s)
    capture = [c.transformed(a.matrix) for c in orbit_cameras(3, 64)]
    v = head.mesh.vertices[:20]
    for c, h in zip(capture, a.head_frame_cameras(capture), strict=True):
        x1 = a.to_capture(v) @ c.R.T + c.t
        x2 = v @ h.R.T + h.t
        np.testing.assert_allclose(x1[:, :2] / x1[:, 2:], x2[:, :2] / x2[:, 2:], atol=1e-9)


# --------------------------------------------------------------------------- bad input


def _good_points(head):
    return _sfm_points(head, np.random.default_rng(0), np.eye(3), 1.0, np.zeros(3), n=100)


@pytest.mark.parametrize(
    "case, message",
    [
        ("nothing", "nothing to align to"),
        ("few", "at least 20 points"),
        ("nan", "non-finite"),
        ("shape", "must be (N, 3)"),
        ("masks_no_cameras", "masks need their cameras"),
        ("mask_count", "2 masks for 3 cameras"),
        ("mask_size", "mask 0 is"),
        ("empty_mask", "is empty"),
        ("unknown_landmark", "unknown landmark 'nose'"),
        ("few_landmarks", "landmarks alone need at least 3"),
        ("collinear", "collinear"),
        ("bad_landmark", "3 finite numbers"),
        ("up", "up must be"),
    ],
)
def test_bad_input(head, case, message):
    lm = template_landmarks(head)
    cams = orbit_cameras(3, 32)
    masks = [np.ones((32, 32), bool) for _ in cams]
    for m in masks:
        m[:4] = False
    kwargs = {
        "nothing": {},
        "few": {"points": np.random.default_rng(0).normal(size=(19, 3))},
        "nan": {"points": np.r_[_good_points(head), [[np.nan, 0.0, 0.0]]]},
        "shape": {"points": np.zeros((30, 2))},
        "masks_no_cameras": {"masks": masks},
        "mask_count": {"masks": masks[:2], "cameras": cams},
        "mask_size": {"masks": [np.ones((10, 10), bool)] * 3, "cameras": cams},
        "empty_mask": {"masks": [np.zeros((32, 32), bool)] * 3, "cameras": cams},
        "unknown_landmark": {"landmarks": {"nose": [0, 0, 0]}},
        "few_landmarks": {"landmarks": {"nose_tip": lm["nose_tip"], "chin": lm["chin"]}},
        "collinear": {
            "landmarks": {"nose_tip": [0, 0, 0], "chin": [0, 0, 1], "left_ear": [0, 0, 2]}
        },
        "bad_landmark": {"landmarks": {**lm, "chin": [0.0, np.inf, 0.0]}},
        "up": {"points": _good_points(head), "up": [0.0, 0.0, 0.0]},
    }[case]
    with pytest.raises(GroomfitError, match=re.escape(message)) as info:
        align_head(**kwargs, head=head)
    assert "\n" not in str(info.value)


def _shear() -> list:
    m = np.eye(4)
    m[0, 1] = 0.3
    return m.tolist()


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "cannot read JSON"),
        ('{"per_axis_scale": [1, 1, 1]}', "'matrix' key"),
        (json.dumps({"matrix": np.eye(3).tolist()}), "4 x 4"),
        ('{"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, NaN]]}', "non-finite"),
        (json.dumps({"matrix": [["a"] * 4] * 4}), "must be numbers"),
        (json.dumps({"matrix": _shear()}), "not a similarity"),
        (json.dumps({"matrix": np.diag([-1.0, 1, 1, 1]).tolist()}), "not a similarity"),
        (json.dumps({"matrix": np.diag([1.0, 1, 1, 2]).tolist()}), "last matrix row"),
        (json.dumps({"matrix": np.eye(4).tolist(), "per_axis_scale": [1, 0, 1]}), "per_axis"),
    ],
)
def test_bad_override_file(tmp_path, content, message):
    path = tmp_path / "head.json"
    path.write_text(content)
    with pytest.raises(GroomfitError, match=re.escape(message)) as info:
        load_head_transform(path)
    assert "\n" not in str(info.value)


def test_align_head_keeps_the_lowest_cost_of_its_restarts(monkeypatch):
    from recon.align import solver

    costs = iter([0.8, 0.55, 0.9, 0.6])
    seeds = []

    def fake(seed, **kw):
        seeds.append(seed)
        return HeadAlignment(np.eye(4), 1.0, np.ones(3), next(costs), "points/search")

    monkeypatch.setattr(solver, "align_once", fake)
    best = align_head(points=np.zeros((30, 3)), seed=5)
    assert best.cost == 0.55 and seeds == [5, 6, 7, 8]


def test_long_hair_points_do_not_run_away_to_a_huge_head():
    """SfM points of the long_wavy bench scene (3,000 of them; capture frame =
    template frame): two of four single searches ran away to a head 31x too
    big (every point shrunk onto one patch of its surface, at a lower cost)
    before the total scale bound; align_head then picked that one."""
    from pathlib import Path

    from recon.align.solver import SCALE_RANGE

    pts = np.load(Path(__file__).parent / "data" / "long_wavy_sfm_points.npy").astype(np.float64)
    kw = dict(masks=None, cameras=None, landmarks=None, hair_masks=None, up=[0.0, 1.0, 0.0],
              per_axis_scale=False, head=None)  # fmt: skip
    one = align_once(points=pts, seed=1, **kw)
    assert one.scale < 2.1 * SCALE_RANGE  # the initial guess is ~2 (long hair spreads the points)
    a = align_head(points=pts, up=[0.0, 1.0, 0.0], seed=0)
    assert abs(a.scale - 1.0) < 0.01 and np.abs(a.matrix[:3, 3]).max() < 0.003
