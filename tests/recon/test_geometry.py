"""recon.geometry: the plane-intersection tangent, tolerant carving, the files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prior import GroomfitError
from recon.camera import orbit_cameras
from recon.distortion import project
from recon.geometry import GeometryConfig
from recon.geometry.files import load_volume, read_lines, save_volume, to_frame, write_lines
from recon.geometry.lines import fit_tangents, plane_normals
from recon.geometry.volume import ViewData, Volume, carve, mask_agreement, surface_depth


def _observed_planes(cams, points, tangents, wrong=()):
    """Plane normals ``(N, V, 3)`` of the image lines of ``points`` along ``tangents``;
    the views in ``wrong`` see every line turned by 60 degrees."""
    normals = []
    for i, cam in enumerate(cams):
        uv, _ = project(points, cam)
        uv2, _ = project(points + 1e-3 * tangents, cam)
        d = uv2 - uv
        theta = torch.atan2(d[:, 1], d[:, 0]) % np.pi
        if i in wrong:
            theta = (theta + np.radians(60)) % np.pi
        normals.append(plane_normals(cam, uv, theta))
    return torch.stack(normals, 1)


def test_tangent_from_planes_rejects_a_wrong_view():
    rng = np.random.default_rng(0)
    cams = orbit_cameras(6, 256, seed=1)
    pts = torch.tensor(rng.normal(0, 0.03, (200, 3)), dtype=torch.float32)
    tan = torch.nn.functional.normalize(torch.tensor(rng.normal(size=(200, 3))), dim=1).float()
    normals = _observed_planes(cams, pts, tan, wrong=(3,))
    t, inliers, residual = fit_tangents(normals, torch.ones(200, 6), 5.0)
    cos = (t * tan).sum(1).abs()
    # lines nearly parallel to a camera ray are ill-posed in that view: allow a few
    assert float(torch.quantile(cos, 0.05)) > np.cos(np.radians(2.0))
    assert float(inliers[:, 3].float().mean()) < 0.1
    assert float(inliers[:, [0, 1, 2, 4, 5]].float().mean()) > 0.9
    assert float(residual.median()) < 0.5
    # with the wrong view trusted, the plain least squares is off
    w = torch.ones(200, 6)
    m = torch.einsum("nv,nvc,nvd->ncd", w, normals, normals).double()
    plain = torch.linalg.eigh(m)[1][..., 0].float()
    assert float((plain * tan).sum(1).abs().median()) < float(cos.median())


def _ball_views(cams, centre, radius, wrong=None):
    """Masks of a ball seen by ``cams``; view ``wrong`` gets an empty mask."""
    out = []
    for i, cam in enumerate(cams):
        v, u = np.mgrid[: cam.height, : cam.width]
        uv, z = project(torch.tensor(centre)[None], cam)
        r_px = cam.K[0, 0] * radius / float(z[0])
        mask = (u - float(uv[0, 0])) ** 2 + (v - float(uv[0, 1])) ** 2 <= r_px**2
        if i == wrong:
            mask[:] = False
        out.append(ViewData.build(cam, mask, np.full(mask.shape, np.inf, np.float32)))
    return out


def _none_inside(points):
    return torch.zeros(len(points), dtype=torch.bool)


@pytest.mark.parametrize("k", [0, 1])
def test_carving_tolerates_one_wrong_mask_with_k1(k):
    cams = orbit_cameras(8, 64, target=(0.0, 0.0, 0.0))
    centre, radius = np.zeros(3), 0.05
    views = _ball_views(cams, centre, radius, wrong=2)
    vol = carve(views, -np.full(3, 0.08), np.full(3, 0.08), 0.005, k, 2, _none_inside)
    inner = np.linalg.norm(vol.centres(np.argwhere(np.ones_like(vol.occupied))), axis=1) < 0.04
    kept = vol.occupied.reshape(-1)[inner].mean()
    if k == 1:
        assert kept == 1.0  # the wrong mask carves nothing away
        far = np.linalg.norm(vol.centres(), axis=1)
        # and the other views still carve the hull (8 views leave a few corners)
        assert np.quantile(far, 0.95) < radius + 0.012 and far.max() < radius + 0.03
    else:
        assert kept == 0.0


def test_mask_agreement_singles_out_a_wrong_mask_and_a_bumped_camera():
    cams = orbit_cameras(12, 64, target=(0.0, 0.0, 0.0))
    centre, radius = np.zeros(3), 0.05
    views = _ball_views(cams, centre, radius)
    # view 3: the mask of another object (a ball 4 cm aside in that view); view 7:
    # its camera bumped, so the true ball's mask sits 6 px off
    right = np.asarray(cams[3].R, np.float64)[0]
    aside = _ball_views([cams[3]], centre + 0.04 * right, radius)[0]
    views[3] = ViewData.build(cams[3], aside.mask, views[3].head_depth)
    views[7] = ViewData.build(cams[7], np.roll(views[7].mask, 6, axis=1), views[7].head_depth)
    vol = carve(views, -np.full(3, 0.1), np.full(3, 0.1), 0.004, 2, 2, _none_inside)
    hull = [surface_depth(vol, v.camera) for v in views]
    a = mask_agreement(views, hull, vol.voxel)
    good = np.delete(a, [3, 7])
    assert good.min() > 0.65  # below 1: the hull of 12 views is fatter than the ball
    assert max(a[3], a[7]) < 0.6 * np.median(good)
    # a head in front of the hull hides it: the mask cannot show that hair
    hidden = ViewData.build(cams[0], views[0].mask, np.zeros((64, 64), np.float32))
    assert mask_agreement([hidden], hull[:1], vol.voxel)[0] == 0.0
    with pytest.raises(GroomfitError, match="hull depth"):
        mask_agreement(views, hull[:2], vol.voxel)


def test_surface_depth_of_a_ball():
    cams = orbit_cameras(8, 64, target=(0.0, 0.0, 0.0))
    views = _ball_views(cams, np.zeros(3), 0.05)
    vol = carve(views, -np.full(3, 0.08), np.full(3, 0.08), 0.004, 0, 2, _none_inside)
    cam = cams[0]
    depth = surface_depth(vol, cam)
    c = cam.height // 2
    true = np.linalg.norm(cam.center) - 0.05
    assert abs(depth[c, c] - true) < 0.01
    assert np.isinf(depth[0, 0])


def test_lines_ply_round_trip_and_trimesh(tmp_path):
    import trimesh

    rng = np.random.default_rng(2)
    p = rng.normal(size=(50, 3)).astype(np.float32)
    t = rng.normal(size=(50, 3))
    t = (t / np.linalg.norm(t, axis=1, keepdims=True)).astype(np.float32)
    write_lines(tmp_path / "lines.ply", p, t)
    p2, t2 = read_lines(tmp_path / "lines.ply")
    assert np.array_equal(p, p2) and np.array_equal(t, t2)
    assert b"binary_little_endian" in (tmp_path / "lines.ply").read_bytes()[:80]
    cloud = trimesh.load(tmp_path / "lines.ply", process=False)
    assert np.allclose(np.asarray(cloud.vertices), p)
    props = cloud.metadata["_ply_raw"]["vertex"]["data"]
    assert np.allclose(np.stack([props["nx"], props["ny"], props["nz"]], 1), t)


def test_volume_file_round_trip_and_frame(tmp_path):
    occ = np.random.default_rng(3).random((4, 5, 6)) > 0.5
    vol = Volume(occ, np.array([0.1, -0.2, 0.3]), 0.002)
    m = np.diag([2.0, 2.0, 2.0, 1.0])
    m[:3, 3] = [1.0, 0.0, 0.0]
    save_volume(tmp_path / "volume.npz", vol, m)
    back, m2 = load_volume(tmp_path / "volume.npz")
    assert np.array_equal(back.occupied, occ) and np.allclose(back.origin, vol.origin)
    assert back.voxel == vol.voxel and np.array_equal(m, m2)
    p, t = to_frame(np.ones((1, 3)), np.array([[0.0, 0.0, 1.0]]), m)
    assert np.allclose(p, [[3.0, 2.0, 2.0]]) and np.allclose(t, [[0.0, 0.0, 1.0]])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"voxel_mm": 0},
        {"k": -1},
        {"stride": 0},
        {"min_confidence": 2.0},
        {"max_angle_deg": 95.0},
        {"min_inliers": 1},
        {"k": 1.5},
    ],  # fmt: skip
)
def test_config_rejects_bad_settings(kwargs):
    with pytest.raises(GroomfitError):
        GeometryConfig(**kwargs)


def test_fusion_keeps_depths_a_neighbour_confirms():
    from recon.geometry.fusion import consistent, depth_map

    cams = orbit_cameras(8, 256, target=(0.0, 0.0, 0.0))  # ~1.5 mm pixels
    rng = np.random.default_rng(1)
    surface = torch.tensor(rng.uniform(-0.05, 0.05, (100, 3)), dtype=torch.float32)
    # view 1 found these points; view 0 found the same ones, half of them 6 mm deeper
    other = depth_map(cams[1], surface, stride=1)
    assert torch.isfinite(other).sum() > 90 and torch.isinf(other).any()
    ray = surface - torch.as_tensor(cams[0].center, dtype=torch.float32)
    ray = ray / ray.norm(dim=1, keepdim=True)
    found = surface.clone()
    found[::2] += 0.006 * ray[::2]
    # every point of view 1 lands on its own depth map; the moved ones do not,
    # except the few that another point hides (the nearest depth wins)
    ok = consistent(found, [(cams[1], other)], tolerance=0.002, min_views=1)
    assert float(ok[1::2].float().mean()) > 0.9 and float(ok[::2].float().mean()) < 0.2
    assert not consistent(found, [(cams[1], other)], 0.002, min_views=2).any()
