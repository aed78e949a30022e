"""The neural upsampler: features, blending, network invariants, weights, training CLI."""

from __future__ import annotations

import json

import pytest
import torch

from apps.cli import main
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


@pytest.mark.parametrize("category", ["centre_part", "bun"])
def test_scalp_frame_codes_are_the_codes_of_densified_strands(category):
    """Training blends the neighbours turned into the scalp frame and lifted to
    their guides' clearance: the codes it makes equal those of
    prior.densify.combine's strands (a bun's scalp-hugging guides are lifted a lot)."""
    from prior.guide_grid import guide_map
    from prior.train.upsampler import scalp_frame_neighbours, training_pair

    groom = generate(category, 1_000_000, roots="guide")
    nb = neighbours(DENSE_RES)
    gmap = guide_map(groom.strands, texels=groom.texels)
    pair = training_pair(gmap.strands, gmap.present, torch.zeros(0, 144),
                         torch.zeros(0, dtype=torch.bool), bands=8)  # fmt: skip
    assert pair.lift_codes.shape[0] > 100 and (pair.lift_index >= 0).sum() == len(pair.lift_codes)
    w = torch.rand(5, *DENSE_RES, generator=torch.Generator().manual_seed(1)) * 0.5
    dense = combine(w, groom.strands, texels=groom.texels, frame="scalp")
    x, here, bil = scalp_frame_neighbours(pair, nb, torch.arange(len(nb)))
    mine = blend_codes(nb.gather(w[None]), x, here, bil)[0]
    lookup = {tuple(t): i for i, t in enumerate(nb.uv.numpy().round(6).tolist())}
    rows = [lookup[tuple(t)] for t in dense.root_uv.numpy().round(6).tolist()]
    torch.testing.assert_close(mine[rows], low_frequency_code(dense.points), atol=2e-6, rtol=1e-4)
    unlifted = combine(w, groom.strands, texels=groom.texels, frame="scalp", keep_clearance=False)
    assert (low_frequency_code(unlifted.points) - mine[rows]).abs().max() > 1e-3
    glob = combine(w, groom.strands, texels=groom.texels, frame="global")
    assert (low_frequency_code(glob.points) - mine[rows]).abs().max() > 1e-3  # frames differ


def test_penetration_term_measures_depth_inside_the_head():
    from prior.head import template_head
    from prior.train.upsampler import penetration_mm

    head = template_head()
    scalp = head.scalp(DENSE_RES)
    roots = torch.from_numpy(scalp.positions[scalp.mask][:6]).float()
    normals = torch.from_numpy(scalp.normals[scalp.mask][:6]).float()
    t = torch.linspace(0, 0.05, 100)[None, :, None]
    inward = low_frequency_code(roots[:, None] - t * normals[:, None], bands=8)
    outward = low_frequency_code(roots[:, None] + t * normals[:, None], bands=8)
    as_map = lambda c: c.T.reshape(1, -1, 2, 3)  # noqa: E731  (6 texels as a 2 x 3 map)
    r, m = roots.T.reshape(1, 3, 2, 3), torch.ones(1, 1, 2, 3)
    deep = penetration_mm(as_map(inward), r, m, head.sdf)
    assert 5.0 < float(deep) < 30.0  # points 0..5 cm along the inward normal: mean depth mm
    assert float(penetration_mm(as_map(outward), r, m, head.sdf)) == 0.0
    assert float(penetration_mm(as_map(inward), r, torch.zeros(1, 1, 2, 3), head.sdf)) == 0.0
    c = as_map(inward).clone().requires_grad_(True)
    penetration_mm(c, r, m, head.sdf).backward()
    assert c.grad is not None and c.grad.abs().max() > 0


def test_training_crops_hold_the_full_maps_values(groom):
    """crop_maps puts each texel's features, neighbour codes ((4, C) layout),
    blend and truth where the full dense map has them."""
    from prior.guide_grid import guide_map
    from prior.train.upsampler import (
        crop_maps,
        fit_code_statistics,
        scalp_frame_neighbours,
        training_pair,
    )

    nb = neighbours(DENSE_RES)
    gmap = guide_map(groom.strands, texels=groom.texels)
    codes = low_frequency_code(gmap.strands)
    truth = torch.randn(len(nb), codes.shape[-1])
    pair = training_pair(gmap.strands, gmap.present, truth, torch.ones(len(nb), dtype=torch.bool),
                         bands=8)  # fmt: skip
    up = Upsampler(UpsamplerConfig(width=4, kernel=3))
    fit_code_statistics(up, [pair])
    r0, c0, size = 80, 100, (32, 48)
    m = crop_maps(pair, nb, up, r0, c0, size)
    t = nb.texels
    inside = (t[:, 0] >= r0) & (t[:, 0] < r0 + 32) & (t[:, 1] >= c0) & (t[:, 1] < c0 + 48)
    sel = torch.nonzero(inside)[:, 0]
    loc = t[sel] - torch.tensor([r0, c0])
    x, here, bil = scalp_frame_neighbours(pair, nb, torch.arange(len(nb)))
    feats = up.features(codes[None], gmap.present[None], nb.index, nb.weights, nb.distance)
    at = lambda v: v[..., loc[:, 0], loc[:, 1]]  # noqa: E731
    torch.testing.assert_close(at(m["features"]).T, feats[0, sel])
    torch.testing.assert_close(at(m["roots"]).T, nb.roots[sel] + 2e-4 * nb.normals[sel])
    torch.testing.assert_close(at(m["x"]).permute(2, 0, 1), x[0, sel])
    torch.testing.assert_close(at(m["here"]).T, here[0, sel])
    torch.testing.assert_close(at(m["bilinear"]).T, bil[0, sel])
    torch.testing.assert_close(at(m["truth"]).T, truth[sel])
    assert int(m["scalp"].sum()) == len(sel) == int(m["mask"].sum())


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


def test_generator_and_discriminator_follow_only_their_own_losses():
    from prior.train.upsampler import UpsamplerGAN, UpsamplerLossConfig

    torch.manual_seed(0)
    m = UpsamplerGAN(UpsamplerConfig(width=4, kernel=3), UpsamplerLossConfig(rec_weight=0.0))
    torch.nn.init.normal_(m.generator.net.out.weight, std=0.1)
    b, h, w, c = 2, 12, 16, CODE_CHANNELS
    batch = {
        "features": torch.randn(b, 5 * c + 12, h, w),
        "x": torch.randn(b, 4, c, h, w) * 1e-3,
        "here": torch.ones(b, 4, h, w),
        "bilinear": torch.randn(b, c, h, w) * 1e-3,
        "truth": torch.randn(b, c, h, w) * 1e-3,
        "mask": torch.ones(b, 1, h, w),
        "scalp": torch.ones(b, 1, h, w),
        "roots": torch.full((b, 3, h, w), 0.02) + torch.tensor([0.0, 0.3, 0.0])[:, None, None],
    }
    losses = m(batch)
    assert "pen" in losses  # (roots above the head: nothing inside)
    losses["adv"].backward(retain_graph=True)
    assert all(p.grad is None or p.grad.abs().max() == 0 for p in m.discriminator.parameters())
    assert any(p.grad is not None and p.grad.abs().max() > 0 for p in m.generator.parameters())
    m.zero_grad(set_to_none=True)
    losses["d"].backward()
    assert all(p.grad is None or p.grad.abs().max() == 0 for p in m.generator.parameters())
    assert any(p.grad is not None and p.grad.abs().max() > 0 for p in m.discriminator.parameters())


def test_train_cli_end_to_end_and_weights_round_trip(tmp_path, groom):
    run = tmp_path / "up"
    args = ["train", "upsampler", "-o", str(run), "--categories", "buzz", "--grooms-per-category",
            "1", "--width", "4", "--kernel", "3", "--crop", "16", "24", "--batch", "2",
            "--eval-every", "2", "--threads", "1"]  # fmt: skip
    assert main([*args, "--max-steps", "2"]) == 0
    assert main([*args, "--max-steps", "2"]) == 2  # the run exists: --resume or a new -o
    assert main([*args, "--max-steps", "4", "--resume"]) == 0
    assert sorted(p.name for p in (run / "pairs").iterdir()) == [
        "test-buzz-1000000.npz", "train-buzz-0.npz"]  # fmt: skip
    meta = json.loads((run / "model.json").read_text())
    assert meta["steps"] == 4 and meta["config"]["width"] == 4
    assert {"texel_err_mm", "upsampler_penetration_permille", "bilinear_penetration_permille",
            "nn_penetration_permille"} <= set(meta["metrics"])  # fmt: skip
    up = Upsampler.load(run / "model.safetensors")
    w = up.weight_map(groom.strands, texels=groom.texels)
    assert w.shape == (5, *DENSE_RES) and torch.isfinite(w).all()


def test_train_cli_refuses_bad_arguments(tmp_path):
    base = ["train", "upsampler", "-o", str(tmp_path / "x")]
    assert main([*base, "--data", str(tmp_path)]) == 2
    assert main([*base, "--categories", "nonsense"]) == 2
    assert main([*base, "--gan-weight", "0", "--rec-weight", "0"]) == 2
    assert main([*base, "--pen-weight", "-1"]) == 2
    assert main(["train", "strand-vae", "-o", str(tmp_path / "y")]) == 2  # needs --data
    assert not (tmp_path / "x").exists()


def test_loading_bad_weights_says_what_is_wrong(tmp_path):
    with pytest.raises(GroomfitError, match="train upsampler"):
        Upsampler.load(tmp_path / "missing.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(GroomfitError, match="not upsampler weights"):
        Upsampler.load(tmp_path / "junk.safetensors")
    from prior.weights import WEIGHTS_DIR

    with pytest.raises(GroomfitError, match="not the upsampler"):
        Upsampler.load(WEIGHTS_DIR / "strand_vae.safetensors")


def test_densify_cli_method_flags(tmp_path, capsys):
    guides = tmp_path / "g.data"
    assert main(["synth", "--category", "buzz", "--seed", "0", "--roots", "guide", "-o",
                 str(guides)]) == 0  # fmt: skip
    out = tmp_path / "d.ply"
    assert main(["densify", str(guides), "-o", str(out), "--method", "neural", "--no-neural"]) == 2
    assert not out.exists()
    quick = ["--duplicates", "1", "--wisps", "0", "--noise", "0", "--no-penetration", "--json"]
    points = {}
    for flags, method in (([], "neural"), (["--no-neural"], "bilinear"),
                          (["--no-neural", "--method", "nearest"], "nearest"),
                          (["--method", "bilinear"], "bilinear")):  # fmt: skip
        capsys.readouterr()
        assert main(["densify", str(guides), "-o", str(out), *quick, *flags]) == 0
        assert json.loads(capsys.readouterr().out)["method"] == method
        from prior.formats import read_curves

        points.setdefault(method, []).append(read_curves(out).points)
    assert (points["bilinear"][0] == points["bilinear"][1]).all()
    assert not (points["neural"][0] == points["bilinear"][0]).all()  # neural by default


def test_shipped_upsampler_beats_bilinear_across_a_parting():
    """The shipped weights, on a centre parting they were neither trained nor
    validated on: fewer strands inside the head than bilinear (7.4 against 4.2
    per mille; nearest 0)."""
    from prior.refine import penetration_permille
    from prior.upsampler import VALIDATION_SEEDS

    g = generate("centre_part", 1_000_000 + VALIDATION_SEEDS, roots="guide")
    per = {m: penetration_permille(upsample(g.strands, texels=g.texels, method=m), per="strand")
           for m in ("bilinear", "neural")}  # fmt: skip
    assert per["neural"] < 0.75 * per["bilinear"]


def test_code_offsets_inverts_the_code():
    s = _wavy(3, 4)
    full = low_frequency_code(s, bands=17)
    torch.testing.assert_close(code_offsets(full), s - s[:, :1], atol=1e-6, rtol=1e-4)
    low = code_offsets(low_frequency_code(s))  # bands >= 8 dropped: close, not equal
    assert 0 < (low - (s - s[:, :1])).norm(dim=-1).mean() < 2e-3


def test_training_pair_of_guides_that_need_no_lift():
    """Guides standing straight off the scalp: no transported copy sinks below its
    guide's clearance, so the pair has no lift (and building it does not fail)."""
    from prior.head import GUIDE_RES, template_head
    from prior.train.upsampler import training_pair

    scalp = template_head().scalp(GUIDE_RES)
    pos = torch.from_numpy(scalp.positions[scalp.mask]).float()
    nrm = torch.from_numpy(scalp.normals[scalp.mask]).float()
    guides = pos[:, None] + nrm[:, None] * torch.linspace(0.01, 0.05, 100)[None, :, None]
    guides[:, 0] = pos
    pair = training_pair(guides, torch.ones(len(pos), dtype=torch.bool), torch.zeros(0, 144),
                         torch.zeros(0, dtype=torch.bool), bands=8)  # fmt: skip
    assert pair.lift_codes.shape == (0, 144) and bool((pair.lift_index == -1).all())
