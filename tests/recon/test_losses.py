"""recon.losses: values against hand computations, gradcheck in float64."""

from __future__ import annotations

import math

import pytest
import torch

from recon.losses import (
    coverage_loss,
    huber,
    local_orientation,
    local_orientation_loss,
    orientation_error,
    orientation_loss,
    outside_loss,
    penetration_loss,
    robust_view_mean,
    robust_weights,
)


def _field(theta_deg: float, w: float = 1.0) -> torch.Tensor:
    t = math.radians(theta_deg)
    return torch.tensor([[w, w * math.cos(2 * t), w * math.sin(2 * t)]], dtype=torch.float64)


@pytest.mark.parametrize(
    "phi, theta, expected",
    [(30.0, 30.0, 0.0), (0.0, 90.0, 1.0), (1.0, 179.0, math.sin(math.radians(2)) ** 2),
     (10.0, 55.0, 0.5), (200.0, 20.0, 0.0)],
)  # fmt: skip
def test_orientation_loss_is_sin_squared_without_wraparound(phi, theta, expected):
    d = 50.0 * torch.tensor(
        [[math.cos(math.radians(phi)), math.sin(math.radians(phi))]], dtype=torch.float64
    )
    s, w = orientation_loss(d, _field(theta), eps=1e-9)
    assert float(w) == 1.0
    assert float(s) == pytest.approx(expected, abs=1e-9)


def test_orientation_error_is_the_loss_per_segment_for_any_leading_shape():
    g = torch.Generator().manual_seed(3)
    d = torch.randn(2, 5, 2, generator=g, dtype=torch.float64)
    theta = torch.rand(2, 5, generator=g, dtype=torch.float64) * math.pi
    w = torch.rand(2, 5, generator=g, dtype=torch.float64)
    field = torch.stack([w, w * torch.cos(2 * theta), w * torch.sin(2 * theta)], -1)
    err = orientation_error(d, field)
    assert err.shape == (2, 5)
    s, _ = orientation_loss(d.reshape(-1, 2), field.reshape(-1, 3))
    assert float(err.sum()) == pytest.approx(float(s), abs=1e-12)
    assert float(orientation_loss(d[0, :1], field[0, :1])[0]) == pytest.approx(float(err[0, 0]))


def test_orientation_loss_weights_by_confidence_and_fades_end_on_segments():
    d = torch.tensor([[10.0, 0.0], [0.0, 10.0]], dtype=torch.float64)
    f = torch.cat([_field(90.0, 0.25), _field(0.0, 0.0)])
    s, w = orientation_loss(d, f, eps=1e-9)
    assert float(s) == pytest.approx(0.25) and float(w) == pytest.approx(0.25)
    # a point-like projection (no angle) scores w/2: neither rewarded nor fitted to noise
    s0, _ = orientation_loss(torch.zeros(1, 2, dtype=torch.float64), _field(0.0))
    assert float(s0) == pytest.approx(0.5)


def test_orientation_loss_gradcheck():
    g = torch.Generator().manual_seed(0)
    d = torch.randn(5, 2, dtype=torch.float64, generator=g).requires_grad_(True)
    f = torch.rand(5, 3, dtype=torch.float64, generator=g).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda d, f: orientation_loss(d, f)[0], (d, f))


def test_orientation_loss_gradient_turns_segment_towards_the_measured_angle():
    d = torch.tensor([[10.0, 1.0]], dtype=torch.float64, requires_grad=True)  # ~5.7 deg
    orientation_loss(d, _field(45.0))[0].backward()
    # rotating towards 45 deg (increasing y) lowers the loss
    assert d.grad[0, 1] < 0


def _reference_local_orientation(directions, centres, targets, sigma, eps=0.01):
    """:func:`local_orientation` as the plain sum over segments (slow)."""
    out = torch.zeros(len(targets), 2, dtype=directions.dtype)
    for d, c in zip(directions, centres, strict=True):
        n2 = float(d @ d) + eps
        u = torch.stack([(d[0] ** 2 - d[1] ** 2) / n2, 2 * d[0] * d[1] / n2])
        k = torch.exp(-(targets - c).square().sum(1) / (2 * sigma**2))
        out += k[:, None] * u
    return out


def _segments(n: int, size: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    d = 6.0 * torch.randn(n, 2, dtype=torch.float64, generator=g)
    c = 8.0 + (size - 16.0) * torch.rand(n, 2, dtype=torch.float64, generator=g)
    return d, c


@pytest.mark.parametrize("sigma", [1.0, 2.5, 6.0])
def test_local_orientation_matches_the_plain_gaussian_sum(sigma):
    d, c = _segments(60, 64, 0)
    targets = 8.0 + 48.0 * torch.rand(40, 2, dtype=torch.float64,
                                      generator=torch.Generator().manual_seed(1))  # fmt: skip
    fast = local_orientation(d, c, targets, (64, 64), sigma)
    slow = _reference_local_orientation(d, c, targets, sigma)
    # bilinear splatting on cells of sigma / 2 blurs the kernel by a fraction of a cell
    assert (fast - slow).abs().max() < 0.08 * slow.abs().max() + 0.02


def test_local_orientation_of_crossing_strands_is_their_mean_direction():
    # two strands at +-25 deg cross at a pixel measured at 0 deg
    a = math.radians(25.0)
    d = 10.0 * torch.tensor([[math.cos(a), math.sin(a)], [math.cos(a), -math.sin(a)]],
                            dtype=torch.float64)  # fmt: skip
    c = torch.tensor([[20.0, 20.0], [20.0, 21.0]], dtype=torch.float64)
    t = torch.tensor([[20.0, 20.5]], dtype=torch.float64)
    local = local_orientation(d, c, t, (40, 40), 2.0)
    s, w = local_orientation_loss(local, _field(0.0))
    assert float(s / w) < 0.01
    # compared with either strand alone, the pixel would cost sin^2(25 deg)
    s1, _ = orientation_loss(d[:1], _field(0.0))
    assert float(s1) == pytest.approx(math.sin(a) ** 2, rel=1e-3)


def test_local_orientation_loss_without_segments_near_is_that_of_a_random_angle():
    d = torch.tensor([[10.0, 0.0]], dtype=torch.float64)
    c = torch.tensor([[5.0, 5.0]], dtype=torch.float64)
    local = local_orientation(d, c, torch.tensor([[90.0, 90.0]], dtype=torch.float64),
                              (100, 100), 2.0)  # fmt: skip
    assert local.abs().max() < 1e-9
    s, w = local_orientation_loss(local, _field(30.0, 0.8))
    assert float(s) == pytest.approx(0.4) and float(w) == pytest.approx(0.8)


def test_local_orientation_gradcheck():
    g = torch.Generator().manual_seed(2)
    d = (6.0 * torch.randn(4, 2, dtype=torch.float64, generator=g)).requires_grad_(True)
    # off the integer cell corners, where a bilinear splat has a kink
    c = (3.1 + 8.8 * torch.rand(4, 2, dtype=torch.float64, generator=g)).requires_grad_(True)
    t = torch.tensor([[6.0, 7.0], [9.5, 8.0], [11.0, 4.0]], dtype=torch.float64)
    f = torch.rand(3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3))

    def fn(d, c):
        return local_orientation_loss(local_orientation(d, c, t, (16, 16), 2.0), f)[0]

    assert torch.autograd.gradcheck(fn, (d, c))


def test_local_orientation_refuses_bad_input():
    d, c = _segments(3, 16, 0)
    with pytest.raises(ValueError, match="sigma"):
        local_orientation(d, c, c, (16, 16), 0.0)
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        local_orientation(d, c[:2], c, (16, 16), 1.0)
    with pytest.raises(ValueError, match=r"\(M, 2\)"):
        local_orientation_loss(d, torch.zeros(2, 3, dtype=torch.float64))


def test_huber_and_outside_loss():
    x = torch.tensor([0.0, 1.0, 2.0, 6.0], dtype=torch.float64)
    assert huber(x, 2.0).tolist() == pytest.approx([0.0, 0.25, 1.0, 5.0])
    assert float(outside_loss(x, 2.0)) == pytest.approx(6.25 / 4)
    assert float(outside_loss(torch.zeros(0))) == 0.0
    x.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: outside_loss(x + 0.3, 2.0), (x,))
    with pytest.raises(ValueError):
        outside_loss(torch.zeros(3, 1))


def test_coverage_loss_brute_force_and_given_nearest_agree_and_pull_the_nearest_point():
    pts = torch.tensor(
        [[0.0, 0.0], [10.0, 0.0], [30.0, 30.0]], dtype=torch.float64, requires_grad=True
    )
    targets = torch.tensor([[12.0, 0.0], [31.0, 30.0]], dtype=torch.float64)
    a = coverage_loss(pts, targets, delta=4.0)
    b = coverage_loss(pts, targets, delta=4.0, nearest=torch.tensor([1, 2]))
    assert float(a.detach()) == pytest.approx(float(b.detach()))
    assert float(a.detach()) == pytest.approx((0.5 * 4 / 4 + 0.5 * 1 / 4) / 2)
    a.backward()
    assert pts.grad[0].abs().sum() == 0  # not the nearest of any target
    assert pts.grad[1, 0] < 0  # moves right, towards (12, 0)
    assert torch.autograd.gradcheck(lambda p: coverage_loss(p, targets, 4.0), (pts,))


def test_coverage_loss_edge_cases():
    p = torch.zeros(2, 2)
    assert float(coverage_loss(p, torch.zeros(0, 2))) == 0.0
    assert float(coverage_loss(torch.zeros(0, 2), torch.zeros(3, 2))) == 1e3
    with pytest.raises(ValueError):
        coverage_loss(torch.zeros(2, 3), torch.zeros(2, 2))


def test_penetration_loss():
    sdf = torch.tensor([0.01, 0.002, 0.0, -0.003], dtype=torch.float64)
    # mm^2: outside the margin nothing; 2 mm short -> 4; 5 mm short -> 25
    assert float(penetration_loss(sdf, 0.002)) == pytest.approx((0 + 0 + 4 + 25) / 4)
    sdf = torch.tensor([0.0005, -0.001], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda s: penetration_loss(s), (sdf,))


def test_robust_view_mean_downweights_outlier_views():
    same = torch.full((6,), 0.2)
    mean, w = robust_view_mean(same)
    assert float(mean) == pytest.approx(0.2)
    assert torch.allclose(w, w[0].expand(6))
    losses = torch.tensor([0.1, 0.12, 0.11, 0.09, 0.1, 2.0], requires_grad=True)
    mean, w = robust_view_mean(losses)
    assert w[-1] < 0.05 * w[0]
    assert float(mean.detach()) < 0.2  # the plain mean would be 0.42
    mean.backward()
    assert losses.grad[-1] < losses.grad[0]
    with pytest.raises(ValueError):
        robust_view_mean(torch.zeros(0))


def test_trust_lets_a_view_keep_its_pull():
    losses = torch.tensor([0.1, 0.12, 0.11, 0.09, 0.1, 2.0], dtype=torch.float64,
                          requires_grad=True)  # fmt: skip
    _, by_loss = robust_view_mean(losses)
    # the far-off view's mask agrees with the others: the groom is what is wrong there
    mean, w = robust_view_mean(losses, trust=torch.ones(6, dtype=torch.float64))
    assert torch.allclose(w, torch.ones(6, dtype=torch.float64))
    assert float(mean.detach()) == pytest.approx(float(losses.detach().mean()))
    # the others contradict its mask: its loss discounts it as before
    trust = torch.tensor([1.0, 1.0, 1.0, 1.0, 1.0, 0.0], dtype=torch.float64)
    _, w = robust_view_mean(losses, trust=trust)
    assert float(w[-1]) == pytest.approx(float(by_loss[-1])) and float(w[-1]) < 0.05
    _, half = robust_view_mean(losses, trust=torch.full((6,), 0.5, dtype=torch.float64))
    assert torch.allclose(half, by_loss.sqrt())
    mean, w = robust_view_mean(losses, trust=trust)
    mean.backward()  # the weights are held constant for the gradient
    assert torch.allclose(losses.grad, w / w.sum())
    for bad in (torch.ones(3), torch.tensor([1.0, 1.0, 1.0, 1.0, 1.0, 1.5])):
        with pytest.raises(ValueError, match="trust"):
            robust_view_mean(losses, trust=bad)


def test_robust_weights():
    w = robust_weights(torch.tensor([0.1, 0.12, 0.1, 0.11, 0.6]))
    assert float(w[:4].min()) > 0.85 and float(w[4]) < 0.25
    assert torch.allclose(robust_weights(torch.zeros(3)), torch.ones(3))  # all perfect
    with pytest.raises(ValueError):
        robust_weights(torch.zeros(0))
