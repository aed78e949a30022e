"""recon.silhouette (stage 5c): strands partly outside the hair masks are
fitted into them on their own, then the ones still outside are carved; a mask
the others reject has no say in either."""

from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch

from recon.config import ObjectiveConfig
from recon.losses import orientation_error
from recon.objective import Objective
from recon.project import ViewMaps, orientation_field, project, sample_maps, visibility
from recon.silhouette import (
    OUTSIDE_PX,
    MaskViews,
    carve_strands,
    carved_fraction,
    fit_to_masks,
    front_segments,
    mask_cost,
    voting_views,
)
from tests.recon.views_scene import camera, plane_view


def _line_view(eye, truth: torch.Tensor, size: int = 128) -> ViewMaps:
    """A ``size``-px camera at ``eye`` looking at the origin (0.5 mm per pixel
    of 512 at 0.5 m) whose hair mask is ``truth (L, 3)`` (a straight line)
    drawn 1 px wide, with the line's orientation."""
    cam = camera(size, 2.0 * size, eye)
    uv, _ = project(truth, cam)
    mask = np.zeros((size, size), np.uint8)
    cv2.polylines(mask, [np.round(uv.numpy()).astype(np.int32)], False, 1, 1)
    mask = mask.astype(bool)
    outside = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    vv, uu = np.nonzero(mask)
    du, dv = (uv[-1] - uv[0]).tolist()
    theta = np.full(mask.shape, np.arctan2(dv, du))
    return ViewMaps(
        camera=cam, field=orientation_field(theta, np.ones(mask.shape), mask),
        outside=torch.from_numpy(outside.astype(np.float32)),
        mask_pixels=torch.tensor(np.stack([uu, vv], 1), dtype=torch.float32),
        head_depth=torch.full(mask.shape, float("inf")),
    )  # fmt: skip


def _sparse_scene():
    """One true 8 cm strand along y through the origin, seen 1 px wide by three
    views 0.5 m away; a fitted strand from the same root whose tip is 14 mm
    off it; the true strand itself."""
    y = torch.linspace(-0.04, 0.04, 100)
    truth = torch.stack([torch.zeros_like(y), y, torch.zeros_like(y)], 1)
    views = [_line_view(eye, truth) for eye in ((0, 0, 0.5), (0.5, 0, 0), (0.35, 0.1, 0.35))]
    t = torch.linspace(0, 1, 100)[:, None]
    off = truth + t * torch.tensor([0.012, 0.0, -0.008])
    return views, torch.stack([off, truth])


def test_a_strand_between_the_hairs_the_masks_show_moves_onto_them():
    views, strands = _sparse_scene()
    obj = Objective(views, torch.ones(3), None, ObjectiveConfig(point_stride=1))
    before = carved_fraction(strands, obj)
    assert float(before[0]) > 0.5 and float(before[1]) == 0.0
    out, summary = fit_to_masks(strands.numpy(), obj, steps=60)
    miss = np.linalg.norm(out[..., [0, 2]], axis=-1)  # distance from the true strand, m
    # from 14 mm at the tip to the mask line's width (a pixel is 2 mm here)
    assert miss[0].max() < 2.5e-3
    assert np.array_equal(out[1], strands[1].numpy())  # inside every mask: not moved
    assert np.array_equal(out[:, 0], strands[:, 0].numpy())  # roots fixed
    assert summary["fitted"] == 1 and summary["strands"] == 2 and summary["put_back"] == 0
    assert summary["moved_mm"]["median"] == pytest.approx(np.linalg.norm(out[0] - strands[0].numpy(), axis=-1).max() * 1e3, abs=0.01)  # fmt: skip
    assert float(carved_fraction(torch.from_numpy(out), obj)[0]) == 0.0
    # one group of points per step in turn (the default is two) reaches the masks as well
    for groups in (1, 3):
        other, summary = fit_to_masks(strands.numpy(), obj, steps=60, groups=groups)
        assert np.linalg.norm(other[0, :, [0, 2]], axis=0).max() < 2.5e-3
        assert summary["groups"] == groups
    with pytest.raises(ValueError, match="steps"):
        fit_to_masks(strands.numpy(), obj, steps=0)
    with pytest.raises(ValueError, match="groups"):
        fit_to_masks(strands.numpy(), obj, groups=0)


def test_a_mask_the_others_reject_has_no_say_in_the_fit():
    views, strands = _sparse_scene()
    wrong = _line_view((0, 0, 0.5), strands[0] + torch.tensor([0.03, 0.0, 0.0]))
    good = Objective(views, torch.ones(3), None, ObjectiveConfig(point_stride=1))
    trusting = Objective([*views, wrong], torch.ones(3), None, ObjectiveConfig(point_stride=1),
                         view_trust=torch.tensor([0.9, 0.8, 0.9, 0.2]))  # fmt: skip
    assert len(voting_views(trusting)) == 3
    a, _ = fit_to_masks(strands.numpy(), good, steps=10)
    b, _ = fit_to_masks(strands.numpy(), trusting, steps=10)
    assert np.array_equal(a, b)


def test_a_fit_that_would_enter_the_head_keeps_the_strand_in_place():
    from prior.sdf import SDFGrid

    views, strands = _sparse_scene()
    # a head the true strand runs through near its tip: the
    # fitted strand, outside it, can only reach the masks through it
    axis = torch.linspace(-0.1, 0.1, 41)
    grid = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1)
    centre = torch.tensor([-0.02, 0.03, 0.02])
    head = SDFGrid(grid.sub(centre).norm(dim=-1) - 0.033, torch.full((3,), -0.1), 0.005)
    assert float(head(strands[1]).min()) < 0  # the truth is inside it
    start = strands[:1]
    assert float(head(start[0, 1:]).min()) > 0  # the fitted strand is not
    obj = Objective(
        views, torch.ones(3), head, ObjectiveConfig(point_stride=1, penetration_weight=0.0)
    )
    out, summary = fit_to_masks(start.numpy(), obj, steps=60)
    assert summary["put_back"] == 1 and np.array_equal(out, start.numpy())
    # a penetration term strong enough keeps it out of the head as it moves
    obj = Objective(
        views, torch.ones(3), head, ObjectiveConfig(point_stride=1, penetration_weight=1.0)
    )
    out, summary = fit_to_masks(start.numpy(), obj, steps=60)
    assert summary["put_back"] == 0 and summary["moved_mm"]["median"] > 5.0
    assert float(head(torch.from_numpy(out[0, 1:])).min()) > 0


def test_the_masks_carve_strands_outside_them_but_not_for_one_wrong_mask():
    # at 512 px (x 8 of this 64-px view) the outside distance tolerates 2 px
    empty = np.zeros((64, 64), bool)
    views = [plane_view(), plane_view(), plane_view(mask=empty)]  # the third mask is wrong
    obj = Objective(views, torch.ones(3), None, ObjectiveConfig(point_stride=1))
    t = torch.linspace(-0.03, 0.03, 100)[:, None]
    inside = torch.tensor([0.0, 0.01, 0.0]) + t * torch.tensor([1.0, 0.0, 0.0])
    # x from 1.5 to 7.5 cm, the mask ends at 4 cm (u 47 px)
    half = torch.tensor([0.045, 0.0, 0.0]) + t * torch.tensor([1.0, 0.0, 0.0])
    away = torch.tensor([0.0, 0.05, 0.0]) + t * torch.tensor([1.0, 0.0, 0.0])
    strands = torch.stack([inside, half, away])
    frac = carved_fraction(strands, obj)
    # the wrong mask alone carves nothing; two that agree do
    assert float(frac[0]) == 0.0 and float(frac[2]) == 1.0
    assert 0.5 < float(frac[1]) < 0.7  # the part beyond the mask's edge (+ 2 px at 512)
    assert float(carved_fraction(strands, obj, k=0)[0]) == 1.0
    # a mask the others reject has no vote
    trusting = Objective(views, torch.ones(3), None, ObjectiveConfig(point_stride=1),
                         view_trust=torch.tensor([1.0, 0.9, 0.2]))  # fmt: skip
    assert float(carved_fraction(strands, trusting, k=0)[0]) == 0.0
    assert float(carved_fraction(strands, trusting, k=0)[2]) == 1.0
    kept, summary = carve_strands(strands.numpy(), obj, 0.5)
    assert np.array_equal(kept, strands.numpy()[:1])
    assert summary["dropped"] == 2 and summary["strands"] == 3 and summary["k"] == 1
    # never every strand: a groom the masks reject whole is kept and said so
    kept, summary = carve_strands(strands.numpy()[2:], obj, 0.5)
    assert len(kept) == 1 and summary["dropped"] == 0 and summary["every_strand_carved"]
    assert not carve_strands(strands.numpy(), obj, 0.5)[1]["every_strand_carved"]


def test_mask_views_measure_every_view_at_once_as_one_at_a_time():
    views, strands = _sparse_scene()
    small = _line_view((0.2, -0.1, 0.45), strands[1], size=96)  # another image size
    pts = strands.reshape(-1, 3)[::7]
    for group in (views, [*views, small]):
        masks = MaskViews(group)
        assert isinstance(masks.distance_maps, torch.Tensor) == (group is views)
        uv, z, d = masks.distance(pts)
        unocc, front, d_seen = masks.seen(pts)
        pen, pen_uv, field = masks.penalty(pts)
        assert masks.penalty(pts, field=False)[2] is None
        assert torch.equal(d, d_seen)
        for i, view in enumerate(group):
            ref_uv, ref_z = project(pts, view.camera)
            ref_d = sample_maps(view.outside[None], ref_uv)[:, 0] * 512.0 / max(view.size)
            torch.testing.assert_close(d[i], ref_d, rtol=1e-5, atol=1e-4)
            ref_unocc, ref_front = visibility(ref_uv, ref_z, view.head_depth)
            assert torch.equal(unocc[i], ref_unocc) and torch.equal(front[i], ref_front)
            torch.testing.assert_close(pen_uv[i], ref_uv, rtol=0, atol=1e-4)
            torch.testing.assert_close(field[i], sample_maps(view.field, ref_uv), rtol=0, atol=1e-4)
            inside = ref_d == 0  # all four pixels around the point in the mask
            assert bool((pen[i] >= 0).all()) and bool((pen[i][inside] == 0).all())
        far = d > OUTSIDE_PX + 8.0 * 2  # beyond the quadratic zone by two pixels of this view
        # where the penalty is linear in the distance, reading its map is exact
        torch.testing.assert_close(pen[far], d[far] - OUTSIDE_PX / 2, rtol=1e-5, atol=1e-4)
        assert bool(far.any())
    with pytest.raises(ValueError):
        MaskViews([])


def _random_fields(views: list[ViewMaps], seed: int = 0) -> list[ViewMaps]:
    """``views`` with uniform random orientation fields (every pixel differs)."""
    gen = torch.Generator().manual_seed(seed)
    return [replace(v, field=torch.rand(3, *v.size, generator=gen)) for v in views]


def test_field_at_reads_any_view_at_any_point_as_sample_maps():
    views, strands = _sparse_scene()
    group = _random_fields([*views, _line_view((0.2, -0.1, 0.45), strands[1], size=96)])
    masks = MaskViews(group)
    gen = torch.Generator().manual_seed(1)
    view = torch.randint(0, len(group), (60,), generator=gen)
    uv = torch.rand(60, 2, generator=gen) * 150.0 - 10.0  # some beyond the border
    out = masks.field_at(view, uv)
    for k in range(len(view)):
        ref = sample_maps(group[int(view[k])].field, uv[k : k + 1])[0]
        torch.testing.assert_close(out[k], ref, rtol=0, atol=2e-3)
    inner = torch.rand(8, 2, dtype=torch.float64, generator=gen) * 80.0 + 5.0
    torch.autograd.gradcheck(lambda x: masks.field_at(view[:8], x), (inner.requires_grad_(),))
    with pytest.raises(ValueError):
        masks.field_at(view, uv[:5])


def test_the_fit_scores_its_listedfront_segments_as_every_segment_masked():
    views, strands = _sparse_scene()
    group = _random_fields([*views, _line_view((0.2, -0.1, 0.45), strands[1], size=96)])
    masks = MaskViews(group)
    gen = torch.Generator().manual_seed(2)
    pts = (strands + 0.003 * torch.randn(strands.shape, generator=gen))[:, ::5]  # (2, 20, 3)
    v, (n, m) = len(group), pts.shape[:2]
    seen, front, _ = masks.seen(pts.reshape(-1, 3))
    seen, front = seen.float().reshape(v, n, m), front.reshape(v, n, m)
    both = front[:, :, 1:] & front[:, :, :-1]
    assert bool(both.any()) and not bool(both.all())
    pen, uv, field = masks.penalty(pts.reshape(-1, 3))  # every segment in every view, masked
    uv, field = uv.reshape(v, n, m, 2), field.reshape(v, n, m, 3)
    error = orientation_error(
        uv[:, :, 1:] - uv[:, :, :-1], 0.5 * (field[:, :, 1:] + field[:, :, :-1])
    )
    ref = (pen.reshape(v, n, m) * seen).sum(0).mean(1) / v + 5.0 * (error * both).sum(0).mean(1) / v
    cost = mask_cost(pts, masks, seen, front_segments(front), 5.0)
    torch.testing.assert_close(cost, ref, rtol=1e-4, atol=1e-4)
    no_field = mask_cost(pts, masks, seen, None, 5.0)
    torch.testing.assert_close(no_field, (pen.reshape(v, n, m) * seen).sum(0).mean(1) / v)
    assert bool((cost > no_field).all())
