"""prior.upsampler: the low-frequency code, features, blending, network invariants, weights."""

from __future__ import annotations

import pytest
import torch

from prior import GroomfitError
from prior.densify import combine, upsample
from prior.freq_code import encode
from prior.guide_grid import neighbours
from prior.head import DENSE_RES
from prior.synth import generate
from prior.upsampler import (
    CODE_CHANNELS,
    Upsampler,
    UpsamplerConfig,
    blend_codes,
    code_offsets,
    low_frequency_code,
    neighbour_features,
)


@pytest.fixture(scope="module")
def groom():
    return generate("centre_part", 1_000_000, roots="guide")


def _wavy(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    steps = torch.randn(n, 99, 3, generator=g) * 1e-3 + torch.tensor([0.0, -3e-3, 0.0])
    roots = torch.randn(n, 1, 3, generator=g) * 0.05
    return torch.cat([roots, roots + steps.cumsum(1)], dim=1)


def test_low_frequency_code_is_the_cartesian_frequency_code():
    s = _wavy(5, 0)
    low = low_frequency_code(s).reshape(5, 3, 3, 8, 2)
    full = encode(s).reshape(5, 3, 3, 3, 17)  # (part, segment, axis, band)
    amp, cos, sin = full[:, 0], full[:, 1], full[:, 2]
    torch.testing.assert_close(low[..., 0], (amp * cos)[..., :8], atol=1e-7, rtol=1e-5)
    torch.testing.assert_close(low[..., 1], (amp * sin)[..., :8], atol=1e-7, rtol=1e-5)
    assert low_frequency_code(s).shape == (5, CODE_CHANNELS)


def test_low_frequency_code_is_linear_and_ignores_the_root():
    a, b = _wavy(4, 1), _wavy(4, 2)
    ca, cb = low_frequency_code(a), low_frequency_code(b)
    torch.testing.assert_close(low_frequency_code(0.3 * a + 0.7 * b), 0.3 * ca + 0.7 * cb)
    torch.testing.assert_close(low_frequency_code(a + torch.tensor([0.1, -0.2, 0.3])), ca)
    with pytest.raises(ValueError, match="100, 3"):
        low_frequency_code(torch.zeros(3, 50, 3))


def test_blended_codes_are_the_codes_of_combined_strands(groom):
    """blend_codes (what the discriminator sees) = the code of prior.densify.combine's
    strands in the global frame, for any weight map, including missing neighbours."""
    nb = neighbours(DENSE_RES)
    from prior.guide_grid import guide_map

    gmap = guide_map(groom.strands, texels=groom.texels)
    w = torch.rand(5, *DENSE_RES, generator=torch.Generator().manual_seed(0)) * 0.5
    dense = combine(w, groom.strands, texels=groom.texels, frame="global", keep_clearance=False)
    codes = low_frequency_code(gmap.strands)[None]
    x, here, bil = neighbour_features(codes, gmap.present[None], nb.index, nb.weights)
    mine = blend_codes(nb.gather(w[None]), x, here, bil)[0]
    lookup = {tuple(t): i for i, t in enumerate(nb.uv.numpy().round(6).tolist())}
    rows = [lookup[tuple(t)] for t in dense.root_uv.numpy().round(6).tolist()]
    torch.testing.assert_close(mine[rows], low_frequency_code(dense.points), atol=2e-6, rtol=1e-4)


def test_blend_codes_gradcheck():
    g = torch.Generator().manual_seed(3)
    w = torch.rand(1, 6, 5, generator=g, dtype=torch.float64, requires_grad=True)
    x = torch.randn(1, 6, 4, 7, generator=g, dtype=torch.float64, requires_grad=True)
    here = (torch.rand(1, 6, 4, generator=g) > 0.3).double()
    bil = torch.randn(1, 6, 7, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b, c: blend_codes(a, b, here, c), (w, x, bil))


def test_untrained_upsampler_is_bilinear_interpolation(groom):
    up = Upsampler(UpsamplerConfig(width=8, kernel=3))
    neural = upsample(groom.strands, texels=groom.texels, method="neural", upsampler=up)
    bilinear = upsample(groom.strands, texels=groom.texels, method="bilinear")
    torch.testing.assert_close(neural.points, bilinear.points)
    w = up.weight_map(groom.strands, texels=groom.texels)
    assert w.shape == (5, *DENSE_RES)


def test_pixel_norm_gives_the_same_weights_on_a_crop_as_on_the_full_map():
    """The default normalisation is per texel, so a crop-trained net sees on the
    full map what it saw in training (not so for instance norm)."""
    torch.manual_seed(0)
    feats = torch.randn(1, 5 * CODE_CHANNELS + 12, 40, 48)
    for norm, same in (("pixel", True), ("instance", False)):
        up = Upsampler(UpsamplerConfig(width=8, kernel=3, norm=norm))
        torch.nn.init.normal_(up.net.out.weight, std=0.1)  # not the zero init
        with torch.no_grad():
            full = up(feats)[..., 10:30, 12:36]
            crop = up(feats[..., 2:38, 4:44])[..., 8:28, 8:32]  # 8 texels > receptive field
        assert torch.allclose(full, crop, atol=1e-5) == same, norm


def test_bad_inputs_are_refused():
    with pytest.raises(GroomfitError, match="norm"):
        UpsamplerConfig(norm="batch").validate()
    with pytest.raises(GroomfitError, match="odd"):
        UpsamplerConfig(kernel=4).validate()
    up = Upsampler(UpsamplerConfig(width=4, kernel=3))
    with pytest.raises(ValueError, match="features must be"):
        up(torch.zeros(1, 10, 8, 8))
    with pytest.raises(ValueError, match="codes"):
        neighbour_features(torch.zeros(2, 5, 3), torch.ones(2, 4, dtype=torch.bool),
                           torch.zeros(3, 4, dtype=torch.long), torch.zeros(3, 4))  # fmt: skip
    with pytest.raises(GroomfitError, match="resolution|makes"):
        upsample(torch.zeros(320, 100, 3), method="neural", resolution=(48, 64), upsampler=up)


def test_loading_bad_weights_says_what_is_wrong(tmp_path):
    with pytest.raises(GroomfitError, match="train upsampler"):
        Upsampler.load(tmp_path / "missing.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(GroomfitError, match="not upsampler weights"):
        Upsampler.load(tmp_path / "junk.safetensors")
    from prior.weights import WEIGHTS_DIR

    with pytest.raises(GroomfitError, match="not the upsampler"):
        Upsampler.load(WEIGHTS_DIR / "strand_vae.safetensors")


def test_shipped_upsampler_beats_bilinear_across_a_parting(parting_penetration):
    """The shipped weights, on a centre parting they were neither trained nor
    validated on: fewer strands inside the head than bilinear (7.4 against 4.2
    per mille; nearest 0)."""
    per = parting_penetration
    assert per["neural"] < 0.75 * per["bilinear"] and per["nearest"] == 0.0


def test_code_offsets_inverts_the_code():
    s = _wavy(3, 4)
    full = low_frequency_code(s, bands=17)
    torch.testing.assert_close(code_offsets(full), s - s[:, :1], atol=1e-6, rtol=1e-4)
    low = code_offsets(low_frequency_code(s))  # bands >= 8 dropped: close, not equal
    assert 0 < (low - (s - s[:, :1])).norm(dim=-1).mean() < 2e-3
