import numpy as np
import pytest
import torch

from prior import freq_code as fc
from prior.formats import read_curves
from prior.strands import Strands


def _random_strands(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, 100)
    # wavy, curly strands 5-60 cm long: a drift plus a helix plus noise
    length = 0.05 + 0.55 * torch.rand(n, 1, generator=g)
    radius = 0.002 + 0.01 * torch.rand(n, 1, generator=g)
    turns = 2 + 20 * torch.rand(n, 1, generator=g)
    ang = 2 * torch.pi * turns * t
    pts = torch.stack(
        [radius * torch.cos(ang), -length * t, radius * torch.sin(ang)], dim=-1
    ) + 0.001 * torch.randn(n, 100, 3, generator=g).cumsum(1)
    return pts + torch.randn(n, 1, 3, generator=g) * 0.05


def test_code_size_and_layout():
    assert fc.CODE_SIZE == 459 and fc.NUM_BANDS == 17 and fc.PART_SIZE == 153
    # A pure cosine in y over segment 1 at band 3 lands at the documented index.
    k = torch.arange(fc.SEGMENT_SIZE, dtype=torch.float64)
    d = torch.zeros(99, 3, dtype=torch.float64)
    d[33:66, 1] = 0.01 * torch.cos(2 * torch.pi * 3 * k / 33)
    pts = torch.cat([torch.zeros(1, 3, dtype=torch.float64), d.cumsum(0)])
    code = fc.encode(pts)
    amp = code[fc.AMPLITUDE]
    band = 1 * 51 + 1 * 17 + 3  # segment 1, axis y, band 3
    assert torch.argmax(amp) == band
    assert amp[band] == pytest.approx(0.01 * 33 / 2)
    assert code[fc.COS][band] == pytest.approx(1.0) and abs(code[fc.SIN][band]) < 1e-9
    # zero amplitude -> phase (1, 0)
    assert code[fc.COS][0] == 1.0 and code[fc.SIN][0] == 0.0


def test_round_trip_random_strands_float32():
    pts = _random_strands(500).float()
    back = fc.decode(fc.encode(pts), pts[:, 0])
    err_mm = (back - pts).norm(dim=-1).max().item() * 1000
    assert err_mm < 1e-3


def test_round_trip_real_strands(real_dev):
    curves = read_curves(real_dev / "digital-salon" / "harolongo.data")
    pts = Strands.from_curves(curves).points  # (7905, 100, 3) float32 metres
    back = fc.decode(fc.encode(pts), pts[:, 0])
    assert (back - pts).norm(dim=-1).max().item() * 1000 < 1e-3


def test_batched_shapes_and_broadcast_roots():
    pts = _random_strands(6).reshape(2, 3, 100, 3)
    code = fc.encode(pts)
    assert code.shape == (2, 3, 459)
    out = fc.decode(code, pts[..., 0, :])
    assert out.shape == (2, 3, 100, 3)
    torch.testing.assert_close(out, pts, atol=1e-5, rtol=0)
    shifted = fc.decode(code, torch.tensor([1.0, 2.0, 3.0]))  # one root for all
    torch.testing.assert_close(
        shifted - shifted[..., :1, :], pts - pts[..., :1, :], atol=1e-5, rtol=0
    )


def test_decode_normalises_phase():
    pts = _random_strands(4, seed=3).double()
    code = fc.encode(pts)
    scaled = code.clone()
    scaled[..., fc.COS] *= 3.0
    scaled[..., fc.SIN] *= 3.0
    torch.testing.assert_close(fc.decode(scaled, pts[:, 0]), pts)


def test_gradcheck_decode():
    pts = _random_strands(2, seed=1).double()
    code = fc.encode(pts).requires_grad_(True)
    roots = pts[:, 0].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(fc.decode, (code, roots), eps=1e-6, atol=1e-5)


def test_low_pass_keeps_smooth_part():
    pts = _random_strands(8, seed=2).double()
    code = fc.encode(pts)
    full = fc.low_pass(code, 17)
    torch.testing.assert_close(full, code)
    smooth = fc.decode(fc.low_pass(code, 2), pts[:, 0])
    # curls removed: the low-passed strand is shorter but keeps its overall drift
    assert (Strands(smooth.float()).lengths() < Strands(pts.float()).lengths()).all()
    assert (smooth[:, -1] - pts[:, -1]).norm(dim=-1).max() < 0.05
    with pytest.raises(ValueError):
        fc.low_pass(code, 0)


@pytest.mark.parametrize("shape", [(100, 2), (99, 3), (5,)])
def test_encode_rejects_bad_shapes(shape):
    with pytest.raises(ValueError):
        fc.encode(torch.zeros(shape))


def test_decode_rejects_bad_shapes():
    with pytest.raises(ValueError):
        fc.decode(torch.zeros(3, 458), torch.zeros(3, 3))
    with pytest.raises(ValueError):
        fc.decode(torch.zeros(3, 459), torch.zeros(3, 2))
    _ = np  # numpy used by fixtures elsewhere
