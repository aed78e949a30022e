"""recon.project: visibility against the loop reference, bilinear sampling,
all views at once against one view at a time, nearest points against brute
force, head depth of a sphere."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from recon.camera import Camera, look_at
from recon.project import (
    head_depth,
    nearest_points,
    orientation_field,
    project,
    project_views,
    reference_visibility,
    sample_maps,
    sample_views,
    visibility,
)


def _cameras(model: str = "PINHOLE", dist: tuple[float, ...] = ()) -> list[Camera]:
    """Three views of the origin from 0.5 m, with a skewed, off-centre K."""
    K = np.array([[300.0, 2.0, 40.0], [0.0, 310.0, 30.0], [0.0, 0.0, 1.0]])
    cams = []
    for i, eye in enumerate([(0.0, 0.1, 0.5), (0.5, 0.0, 0.1), (-0.3, 0.2, -0.4)]):
        R, t = look_at(eye, (0.0, 0.0, 0.0))
        cams.append(Camera(f"c{i}", K, R, t, 60, 80, model=model, dist=dist))
    return cams


@pytest.mark.parametrize("model, dist", [("PINHOLE", ()), ("OPENCV", (0.1, -0.05, 1e-3, 2e-3))])
def test_project_views_matches_project_per_view(model, dist):
    g = torch.Generator().manual_seed(0)
    pts = (torch.rand(50, 3, generator=g, dtype=torch.float64) - 0.5) * 0.1
    cams = _cameras(model, dist)
    uv, z = project_views(pts, cams)
    assert uv.shape == (3, 50, 2) and z.shape == (3, 50)
    for i, cam in enumerate(cams):
        ref_uv, ref_z = project(pts, cam)
        torch.testing.assert_close(uv[i], ref_uv, rtol=0, atol=1e-9)
        torch.testing.assert_close(z[i], ref_z, rtol=0, atol=1e-12)
    small = pts[:4].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: project_views(p, cams), (small,))
    # the gradient of any use of both outputs is project's, view by view
    weights = torch.rand(3, 50, 3, generator=g, dtype=torch.float64)
    grads = []
    for stacked in (True, False):
        p = pts.clone().requires_grad_(True)
        if stacked:
            uv, z = project_views(p, cams)
        else:
            pairs = [project(p, c) for c in cams]
            uv, z = torch.stack([a for a, _ in pairs]), torch.stack([b for _, b in pairs])
        ((uv * weights[..., :2]).sum() + (z * weights[..., 2]).sum()).backward()
        grads.append(p.grad)
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError):
        project_views(pts[None], cams)
    with pytest.raises(ValueError):
        project_views(pts, [])


def test_sample_views_matches_sample_maps_per_view():
    g = torch.Generator().manual_seed(2)
    maps = torch.rand(3, 2, 6, 8, generator=g, dtype=torch.float64)
    uv = torch.rand(3, 20, 2, generator=g, dtype=torch.float64) * torch.tensor([9.0, 7.0]) - 0.5
    out = sample_views(maps, uv)
    assert out.shape == (3, 20, 2)
    for i in range(3):
        torch.testing.assert_close(out[i], sample_maps(maps[i], uv[i]), rtol=0, atol=1e-12)
    small = uv[:, :3].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: sample_views(maps, p), (small,))
    with pytest.raises(ValueError):
        sample_views(maps[0], uv)
    with pytest.raises(ValueError):
        sample_views(maps, uv[:2])


def test_orientation_field_doubles_the_angle_and_masks():
    theta = np.array([[0.0, np.pi / 2], [np.pi / 4, np.nan]], dtype=np.float32)
    conf = np.array([[1.0, 0.5], [2.0, 1.0]], dtype=np.float32)
    mask = np.array([[True, True], [False, True]])
    f = orientation_field(theta, conf, mask).numpy()
    assert f.shape == (3, 2, 2)
    np.testing.assert_allclose(f[:, 0, 0], [1.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(f[:, 0, 1], [0.5, -0.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(f[:, 1, 0], 0.0)  # outside the mask
    np.testing.assert_allclose(f[:, 1, 1], 0.0)  # unmeasured
    with pytest.raises(ValueError):
        orientation_field(theta, conf[:1], mask)


def test_visibility_matches_the_loop_reference():
    g = torch.Generator().manual_seed(1)
    n, h, w = 400, 24, 32
    uv = torch.rand(n, 2, generator=g) * torch.tensor([w + 6.0, h + 6.0]) - 3.0
    depth = 1.0 + 0.05 * torch.rand(n, generator=g)
    depth[:5] = -1.0  # behind the camera
    head = torch.full((h, w), float("inf"))
    head[:, : w // 2] = 1.02  # the left half of the image is covered by a head at 1.02
    unocc, front = visibility(uv, depth, head, cell=4, layer=0.01)
    ref_u, ref_f = reference_visibility(uv, depth, head, cell=4, layer=0.01)
    assert torch.equal(unocc, ref_u) and torch.equal(front, ref_f)
    assert not unocc[:5].any()
    assert 0 < int(front.sum()) < int(unocc.sum()) < n
    left = uv[:, 0].round() < w // 2
    assert not (unocc & left & (depth > 1.02 + 0.003)).any()


def test_sample_maps_is_bilinear_with_integer_pixel_centres():
    maps = torch.arange(12, dtype=torch.float64).reshape(1, 3, 4)  # value = 4 v + u
    uv = torch.tensor(
        [[0.0, 0.0], [3.0, 2.0], [1.5, 0.5], [2.25, 1.0], [9.0, 1.0]], dtype=torch.float64
    )
    out = sample_maps(maps, uv)[:, 0]
    assert out.tolist() == pytest.approx([0.0, 11.0, 3.5, 6.25, 7.0])  # border beyond the edge
    uv = torch.tensor([[1.3, 0.7], [2.6, 1.2]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p: sample_maps(maps, p), (uv,))
    with pytest.raises(ValueError):
        sample_maps(maps[0], uv)


def test_nearest_points_agrees_with_brute_force_to_pixel_accuracy():
    g = torch.Generator().manual_seed(2)
    h, w = 60, 80
    pts = torch.rand(150, 2, generator=g) * torch.tensor([w - 1.0, h - 1.0])
    pts = torch.cat([pts, torch.tensor([[-50.0, 10.0]])])  # outside: never chosen
    targets = torch.rand(300, 2, generator=g) * torch.tensor([w - 1.0, h - 1.0])
    idx = nearest_points(pts, targets, h, w)
    assert idx.max() < 150
    fast = (pts[idx] - targets).norm(dim=1)
    brute = torch.cdist(targets, pts).min(1).values
    assert (fast <= brute + 2.0).all()  # both ends rounded to pixels
    assert (fast - brute).mean() < 0.3
    none = nearest_points(torch.full((3, 2), -10.0), targets, h, w)
    assert torch.equal(none, torch.zeros(300, dtype=torch.long))


def test_head_depth_of_a_sphere():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    R, t = look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    K = np.array([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]])
    cam = Camera("c", K, R, t, 64, 64)
    depth = head_depth(cam, torch.from_numpy(sphere.vertices), torch.from_numpy(sphere.faces))
    assert depth.shape == (64, 64)
    c = float(depth[32, 32])
    assert c == pytest.approx(0.9, abs=2e-3)
    assert math.isinf(float(depth[0, 0]))
