"""prior.registry and the built-in priors: names, shapes, gradients, codes round
trips through a file, broken third-party registrations."""

from __future__ import annotations

import pytest
import torch

from prior import GroomfitError
from prior.model import read_codes, save_codes
from prior.protocol import Prior
from prior.registry import BUILTIN, load_prior, prior_names
from prior.weights import WEIGHTS_DIR


def _available():
    names = ["groomgen", "freq-pca", "none"]
    if (WEIGHTS_DIR / "spatial" / "hairstyle_vae.safetensors").exists():
        names.append("spatial-vae")
    return names


def test_builtin_names_and_unknown_prior():
    assert prior_names()[: len(BUILTIN)] == ["groomgen", "spatial-vae", "freq-pca", "none"]
    with pytest.raises(GroomfitError, match="unknown prior 'nope'"):
        load_prior("nope")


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


def test_broken_third_party_priors_fail_clearly(tmp_path, monkeypatch):
    from prior.registry import load_prior

    (tmp_path / "mod").mkdir()
    (tmp_path / "mod" / "broken_priors.py").write_text(
        "def raises(**kw):\n    raise RuntimeError('no weights here')\n"
        "def not_a_prior(**kw):\n    return object()\n"
    )
    for name, target in (("raises", "broken_priors:raises"), ("half", "broken_priors:not_a_prior")):
        dist = tmp_path / "site" / f"b_{name}-0.1.dist-info"
        dist.mkdir(parents=True)
        (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: b-{name}\nVersion: 0.1\n")
        (dist / "entry_points.txt").write_text(f"[groomfit.priors]\n{name} = {target}\n")
    monkeypatch.syspath_prepend(str(tmp_path / "mod"))
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    with pytest.raises(GroomfitError, match="broken_priors:raises.*no weights here"):
        load_prior("raises")
    with pytest.raises(GroomfitError, match="prior 'half' is not a groomfit Prior: it lacks name"):
        load_prior("half")
