"""prior.protocol / prior.registry and the built-in priors: members, shapes,
gradients, codes round trips, bad registrations."""

from __future__ import annotations

import typing

import pytest
import torch

from prior import GroomfitError
from prior.model import read_codes, save_codes
from prior.protocol import MEMBERS, Prior, check_prior
from prior.registry import BUILTIN, load_prior, prior_names
from prior.weights import WEIGHTS_DIR


def _available():
    names = ["groomgen", "freq-pca", "none"]
    if (WEIGHTS_DIR / "spatial" / "hairstyle_vae.safetensors").exists():
        names.append("spatial-vae")
    return names


def test_members_list_matches_the_protocol():
    hints = set(typing.get_type_hints(Prior)) | {
        n for n, v in vars(Prior).items() if callable(v) and not n.startswith("_")
    }
    assert set(MEMBERS) == hints


def test_builtin_names_and_unknown_prior():
    assert prior_names()[: len(BUILTIN)] == ["groomgen", "spatial-vae", "freq-pca", "none"]
    with pytest.raises(GroomfitError, match="unknown prior 'nope'"):
        load_prior("nope")


def test_check_prior_names_missing_members():
    class Half:
        name = "half"
        hairstyle_size = 0

    with pytest.raises(GroomfitError, match="lacks head, roots"):
        check_prior(Half(), "prior 'half'")
    bad = load_prior("none")
    bad.strand_lr = "fast"
    with pytest.raises(GroomfitError, match="strand_lr must be a number > 0"):
        check_prior(bad)


@pytest.mark.parametrize("name", _available())
def test_builtin_prior_decodes_with_gradients(name):
    prior = load_prior(name)
    assert isinstance(prior, Prior) and prior.name == name
    t = len(prior.texels)
    if prior.hairstyle_size:
        u = prior.hairstyle_candidates(3, 2)
        assert u.shape == (2, prior.hairstyle_size)
        assert torch.equal(u, prior.hairstyle_candidates(3, 2))  # seeded
        u = u[:1].clone().requires_grad_(True)
        g = prior.decode_hairstyle(u)
        assert g.strands.shape == (1, t, 100, 3) and g.present.shape == (1, t)
        assert g.latents.shape == (1, t, prior.strand_size)
        (g.strands.sum() + prior.hairstyle_regulariser(u)).backward()
        assert torch.isfinite(u.grad).all() and u.grad.abs().sum() > 0
        z0 = g.latents[0].detach()
    else:
        with pytest.raises(GroomfitError, match="no hairstyle code"):
            prior.hairstyle_candidates(0, 1)
        z0 = prior.initial_strands()
    assert z0.shape == (t, prior.strand_size)
    z = z0.clone().requires_grad_(True)
    strands = prior.decode_strands(z[None])[0]
    assert strands.shape == (t, 100, 3)
    # every guide starts at its root on the scalp
    torch.testing.assert_close(
        strands[:, 0].detach().float(), prior.roots.float(), atol=2e-3, rtol=0
    )
    present = torch.ones(t, dtype=torch.bool)
    (strands.square().sum() + prior.strand_regulariser(z, present)).backward()
    assert torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0


@pytest.mark.parametrize("name", _available())
def test_codes_round_trip_through_a_file(name, tmp_path):
    prior = load_prior(name)
    t = len(prior.texels)
    u = prior.hairstyle_candidates(1, 1) if prior.hairstyle_size else None
    z = prior.decode_hairstyle(u).latents[0] if u is not None else prior.initial_strands()
    present = torch.ones(t, dtype=torch.bool)
    present[::7] = False
    with torch.no_grad():
        want = prior.decode_strands(z[None])[0]
    save_codes(tmp_path / "c.safetensors", prior.codes(u, z, present), prior=prior.name)
    codes, meta = read_codes(tmp_path / "c.safetensors")
    assert meta["prior"] == name
    with torch.no_grad():
        g = prior.decode_codes(codes)
    assert torch.equal(g.present[0], present)
    torch.testing.assert_close(g.strands[0][present], want[present], atol=1e-5, rtol=0)


def test_freq_pca_encodes_held_out_grooms_better_than_its_mean():
    from prior.synth import generate

    prior = load_prior("freq-pca")
    lookup = {(int(r), int(c)): i for i, (r, c) in enumerate(prior.texels.numpy())}
    g = generate("long_wavy", 9001, roots="guide")
    strands = prior.roots[:, None, :].repeat(1, 100, 1).clone()
    present = torch.zeros(len(prior.texels), dtype=torch.bool)
    idx = torch.tensor([lookup[(int(r), int(c))] for r, c in g.texels])
    strands[idx], present[idx] = g.strands.points, True
    with torch.no_grad():
        fit = prior.decode_hairstyle(prior.encode_guides(strands[None], present[None]))
        mean = prior.decode_hairstyle(torch.zeros(1, prior.hairstyle_size))
    err = lambda s: float((s[0][present] - strands[present]).norm(dim=-1).mean())  # noqa: E731
    assert err(fit.strands) < 0.6 * err(mean.strands)
    assert err(fit.strands) < 0.03  # metres


def test_points_prior_is_raw_points():
    prior = load_prior("none")
    z = prior.initial_strands()
    s = prior.decode_strands(z[None])[0]
    seg = (s[:, 1:] - s[:, :-1]).norm(dim=-1)
    torch.testing.assert_close(seg, torch.full_like(seg, 0.12 / 99), atol=1e-6, rtol=0)
    assert float(prior.strand_regulariser(z, torch.ones(len(z), dtype=torch.bool))) < 1e-10
    with pytest.raises(ValueError):
        prior.decode_strands(torch.zeros(1, 5, 9))
