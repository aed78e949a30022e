"""recon.dense_fit: the displacement field against a slow per-strand reference,
gradcheck in float64, its smoothness term, bad shapes; and stage 5 in the
reconstruction (outputs, resume equality, bad settings)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from prior import GroomfitError
from recon.dense_fit import (
    bilinear_at,
    displace,
    field_smoothness,
    knot_weights,
    root_uv_of,
    zero_field,
)
from recon.objective import drift
from tests.conftest import tiny_capture


def _reference_displace(points, root_uv, field):
    """One strand, one point at a time: bilinear lookup on the texel grid
    (texel (0, 0) at UV 0, (H-1, W-1) at UV 1, clamped), then linear along
    the knots, the root at knot position 0 with zero displacement."""
    k, _, h, w = field.shape
    n, length, _ = points.shape
    out = points.clone()
    for s in range(n):
        x = float(root_uv[s, 0].clamp(0, 1)) * (w - 1)
        y = float(root_uv[s, 1].clamp(0, 1)) * (h - 1)
        x0, y0 = min(int(np.floor(x)), w - 2), min(int(np.floor(y)), h - 2)
        fx, fy = x - x0, y - y0
        knots = [torch.zeros(3, dtype=field.dtype)]
        for j in range(k):
            f = field[j]
            knots.append(
                (1 - fy) * ((1 - fx) * f[:, y0, x0] + fx * f[:, y0, x0 + 1])
                + fy * ((1 - fx) * f[:, y0 + 1, x0] + fx * f[:, y0 + 1, x0 + 1])
            )
        for i in range(length):
            t = i * k / (length - 1)
            j = min(int(np.floor(t)), k - 1)
            a = t - j
            out[s, i] = points[s, i] + (1 - a) * knots[j] + a * knots[j + 1]
    return out


def test_displace_matches_the_reference():
    g = torch.Generator().manual_seed(0)
    points = torch.randn(7, 9, 3, generator=g, dtype=torch.float64)
    uv = torch.rand(7, 2, generator=g, dtype=torch.float64)
    uv[0] = torch.tensor([0.0, 1.0])  # the grid's corners
    uv[1] = torch.tensor([1.0, 0.0])
    field = torch.randn(3, 3, 4, 5, generator=g, dtype=torch.float64)
    fast = displace(points, uv, field)
    torch.testing.assert_close(fast, _reference_displace(points, uv, field))
    assert torch.equal(fast[:, 0], points[:, 0])  # roots never move


def test_bilinear_at_matches_grid_sample():
    from torch.nn import functional as F

    g = torch.Generator().manual_seed(2)
    grid = torch.randn(5, 6, 7, generator=g, dtype=torch.float64)
    uv = torch.rand(40, 2, generator=g, dtype=torch.float64) * 1.2 - 0.1  # some outside: clamped
    uv[:4] = torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.0, 1.0], [1.0, 0.0]])
    ref = F.grid_sample(grid[None], (2 * uv - 1)[None, None], mode="bilinear",
                        padding_mode="border", align_corners=True)[0, :, 0].t()  # fmt: skip
    torch.testing.assert_close(bilinear_at(grid, uv), ref)
    torch.testing.assert_close(
        bilinear_at(grid, uv[:4])[:, 0], grid[0, [0, -1, -1, 0], [0, -1, 0, -1]]
    )


def test_zero_and_constant_fields():
    g = torch.Generator().manual_seed(3)
    points = 0.1 * torch.randn(4, 100, 3, generator=g)  # metres: a head's size
    uv = torch.rand(4, 2, generator=g)
    assert torch.equal(displace(points, uv, zero_field(6, (8, 10))), points)
    c = torch.tensor([0.01, -0.02, 0.005])
    field = c[None, :, None, None].expand(6, 3, 8, 10).contiguous()
    moved = displace(points, uv, field) - points
    ramp = (torch.linspace(0, 6, 100).clamp(max=1.0))[None, :, None]  # to knot 1, then flat
    torch.testing.assert_close(moved, (ramp * c).expand(4, 100, 3), atol=5e-8, rtol=1e-5)
    w = knot_weights(100, 6)
    assert w.shape == (100, 6) and float(w[0].abs().sum()) == 0.0
    t = torch.linspace(0, 6, 100)
    torch.testing.assert_close(w.sum(1), t.clamp(max=1.0))  # unity from knot 1 on


def test_gradcheck_float64():
    g = torch.Generator().manual_seed(1)
    points = torch.randn(3, 5, 3, generator=g, dtype=torch.float64, requires_grad=True)
    uv = torch.rand(3, 2, generator=g, dtype=torch.float64)
    field = torch.randn(2, 3, 3, 4, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p, f: displace(p, uv, f), (points, field))
    assert torch.autograd.gradcheck(field_smoothness, (field,))
    moved = points.detach() + 0.01
    assert torch.autograd.gradcheck(
        lambda m: drift(m, points.detach()), (moved.requires_grad_(True),)
    )


def test_smoothness_and_drift_values():
    assert float(field_smoothness(zero_field(3, (4, 4)))) == 0.0
    # a constant field: only the step from the root's zero to knot 1 counts
    field = torch.zeros(3, 3, 4, 4)
    field[:, 0] = 2.0
    assert float(field_smoothness(field)) == pytest.approx(4.0 / 3)
    rough = torch.zeros(1, 3, 4, 4)
    rough[0, 1, ::2] = 1.0  # alternate rows
    assert float(field_smoothness(rough)) == pytest.approx(1.0 + 0.0 + 0.5)
    p = torch.zeros(2, 5, 3)
    assert float(drift(p + torch.tensor([0.01, 0.0, 0.0]), p)) == pytest.approx(1.0)


def test_bad_shapes():
    p, uv, f = torch.zeros(4, 10, 3), torch.zeros(4, 2), zero_field(2, (3, 3))
    with pytest.raises(ValueError, match="points"):
        displace(torch.zeros(4, 10), uv, f)
    with pytest.raises(ValueError, match="root_uv"):
        displace(p, torch.zeros(3, 2), f)
    with pytest.raises(ValueError, match="field"):
        displace(p, uv, torch.zeros(2, 2, 3, 3))
    with pytest.raises(ValueError, match="field"):
        field_smoothness(torch.zeros(3, 3))
    with pytest.raises(ValueError, match="knot"):
        zero_field(0, (3, 3))


def test_root_uv_of_dense_texels():
    from prior.head import DENSE_RES, template_head

    scalp = template_head().scalp(DENSE_RES)
    pos = torch.from_numpy(scalp.positions[scalp.mask][::997]).float()
    uv = root_uv_of(pos[:, None].repeat(1, 3, 1))
    np.testing.assert_allclose(uv.numpy(), scalp.uv[scalp.mask][::997], atol=1e-6)


# ----------------------------------------------------------------------------- stage 5


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return tiny_capture(tmp_path_factory.mktemp("capture"), "side_part", 2, 1500)


def _config(**kw):
    from prior.refine import RefineConfig
    from recon.config import preset_config

    base = dict(
        candidates=2, bank=False, hairstyle_steps=3, strand_steps=3, dense_steps=6,
        dense_strands=300, checkpoint_every=2, coverage_pixels=200, point_stride=9,
        interpolate=0, max_image_size=96, report=False, grow=False,
        refine=RefineConfig(noise=0.0, wisps=0, duplicates=1),
    )  # fmt: skip
    base.update(kw)
    return preset_config("fast", **base)


def test_dense_fit_moves_the_groom_and_resumes_exactly(capture, tmp_path):
    from prior.formats import read_curves
    from prior.refine import RefineConfig
    from recon.fit import reconstruct

    # without the penetration correction and the carving no strand is removed:
    # the grooms line up (and without stage 5c's own fit only stage 5 moves them)
    kw = dict(refine=RefineConfig(noise=0.0, wisps=0, duplicates=1, penetration=False),
              carve=1.0, snap_steps=0)  # fmt: skip
    off = reconstruct(capture, tmp_path / "off", _config(dense_steps=0, **kw), progress=False)
    assert off.metrics["dense_fit"] is None and "dense_fit" not in off.metrics["history"]
    a = reconstruct(capture, tmp_path / "a", _config(**kw), progress=False)
    s = a.metrics["dense_fit"]
    assert len(a.metrics["history"]["dense_fit"]) == 6 and s["steps"] == 6
    assert s["strands_per_step"] == 300 and s["mean_displacement_mm"] > 0.0
    assert not (tmp_path / "a" / "checkpoints" / "densified.safetensors").exists()
    before = read_curves(off.paths["groom_data"]).points.reshape(-1, 100, 3)
    after = read_curves(a.paths["groom_data"]).points.reshape(-1, 100, 3)
    assert len(after) == a.strands == len(before) and s["removed_penetrating"] == 0
    np.testing.assert_allclose(after[:, 0], before[:, 0], atol=1e-6)  # roots kept
    assert np.abs(after - before).max() > 1e-5  # the rest moved

    def stop(stage, step):
        if stage == "dense_fit" and step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        reconstruct(capture, tmp_path / "b", _config(**kw), progress=False, on_step=stop)
    state = json.loads((tmp_path / "b" / "checkpoints" / "state.json").read_text())
    assert state["stage"] == "dense_fit" and state["step"] == 2
    assert "densify" in state["done"] and "dense_fit" not in state["done"]
    assert (tmp_path / "b" / "checkpoints" / "densified.safetensors").is_file()
    b = reconstruct(capture, tmp_path / "b", _config(**kw), resume=True, progress=False)
    assert (tmp_path / "a" / "groom.data").read_bytes() == (
        tmp_path / "b" / "groom.data"
    ).read_bytes()
    assert a.metrics["history"] == b.metrics["history"]
    assert not (tmp_path / "b" / "checkpoints" / "densified.safetensors").exists()

    # a finished run resumes to the same groom without refitting
    def no_refit(stage, step):
        assert stage != "dense_fit", "a finished dense fit ran again"

    c = reconstruct(capture, tmp_path / "b", _config(**kw), resume=True, progress=False,
                    on_step=no_refit)  # fmt: skip
    assert c.metrics["dense_fit"] == a.metrics["dense_fit"]


def test_dense_fit_is_skipped_in_hairstyle_mode(capture, tmp_path):
    from recon.fit import reconstruct

    r = reconstruct(capture, tmp_path / "h", _config(mode="hairstyle"), progress=False)
    assert r.metrics["dense_fit"] is None and "dense_fit" not in r.metrics["history"]


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"dense_steps": -1}, "dense-steps"),
        ({"dense_knots": 0}, "dense fit"),
        ({"dense_strands": 0}, "dense fit"),
        ({"dense_resolution": (1, 8)}, "dense fit"),
    ],
)
def test_bad_dense_settings(kw, match):
    with pytest.raises(GroomfitError, match=match):
        _config(**kw)
