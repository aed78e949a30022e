import pytest
import torch

from prior import freq_code as fc
from prior.strand_vae import StrandVAE, StrandVAEConfig, strand_vae_loss

TINY = StrandVAEConfig(hidden=32, latent=8)


def _codes(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(n, 100, 3, generator=g).cumsum(1) * 0.003
    return pts, fc.encode(pts)


def test_shapes_and_layer_counts():
    m = StrandVAE(TINY)
    linear = [x for x in m.encoder.modules() if isinstance(x, torch.nn.Linear)]
    assert len(linear) == 7  # paper: 7-layer MLP encoder
    assert len([x for x in m.decoder.modules() if isinstance(x, torch.nn.Linear)]) == 6
    sine = StrandVAE(StrandVAEConfig(hidden=32, latent=8, decoder="modulated-sine"))
    assert (
        len(sine.decoder.synthesis) + 1 == 6
    )  # the paper's decoder: 5 sine layers + linear output
    assert sine.decode(torch.zeros(3, 8)).shape == (3, 459)
    with pytest.raises(ValueError):
        StrandVAE(StrandVAEConfig(decoder="transformer"))
    _, code = _codes()
    m.set_normalisation(code)
    m.eval()
    out, mu, logvar = m(code)
    assert out.shape == (64, 459) and mu.shape == (64, 8) and logvar.shape == (64, 8)
    z = torch.zeros(2, 3, 8)
    assert m.decode(z).shape == (2, 3, 459)
    assert m.decode_strands(z, torch.zeros(2, 3, 3)).shape == (2, 3, 100, 3)
    with pytest.raises(ValueError):
        m.encode(torch.zeros(4, 458))
    with pytest.raises(ValueError):
        m.decode(torch.zeros(4, 9))


def test_loss_is_zero_for_a_perfect_reconstruction():
    _, code = _codes()
    mu = torch.zeros(64, 8)
    loss = strand_vae_loss(TINY, code, code, mu, torch.zeros(64, 8))
    for k in ("amplitude", "phase", "kl", "position_mm", "total"):
        assert float(loss[k]) == pytest.approx(0.0, abs=1e-5), k
    worse = strand_vae_loss(TINY, code * 1.1, code, mu, torch.zeros(64, 8))
    assert float(worse["total"]) > 0.1 and float(worse["position_mm"]) > 0


def test_a_few_steps_reduce_the_loss():
    torch.manual_seed(0)
    # smooth random strands: a random walk's segments are noise no latent can learn
    g = torch.Generator().manual_seed(0)
    pts = (torch.randn(256, 100, 3, generator=g).cumsum(1) * 3e-4).cumsum(1)
    code = fc.encode(pts - pts[:, :1])
    m = StrandVAE(TINY)
    m.set_normalisation(code)
    opt = torch.optim.Adam(m.parameters(), 1e-3)
    first = None
    for _ in range(60):
        out, mu, logvar = m(code)
        loss = strand_vae_loss(TINY, out, code, mu, logvar)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first if first is not None else float(loss.detach())
    assert float(loss.detach()) < 0.7 * first


SPATIAL = StrandVAEConfig(hidden=32, latent=8, representation="spatial")


def test_spatial_representation_round_trips_and_trains():
    pts, _ = _codes(256)
    rel = pts - pts[:, :1]
    m = StrandVAE(SPATIAL)
    code = m.represent(rel)
    assert code.shape == (256, 297)
    roots = torch.randn(256, 3)
    torch.testing.assert_close(m.strands_of(code, roots), rel + roots[:, None], atol=1e-6, rtol=0)
    # the frequency model's represent is the frequency code
    assert torch.equal(StrandVAE(TINY).represent(rel), fc.encode(rel))
    with pytest.raises(ValueError):
        m.encode(fc.encode(rel))  # a 459 code is not a spatial one
    with pytest.raises(ValueError):
        StrandVAE(StrandVAEConfig(representation="wavelet"))
    perfect = strand_vae_loss(SPATIAL, code, code, torch.zeros(256, 8), torch.zeros(256, 8), m)
    assert float(perfect["total"]) == pytest.approx(0.0, abs=1e-6)
    torch.manual_seed(0)
    m.set_normalisation(code)
    opt = torch.optim.Adam(m.parameters(), 1e-3)
    first = None
    for _ in range(60):
        out, mu, logvar = m(code)
        loss = strand_vae_loss(SPATIAL, out, code, mu, logvar, m)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first if first is not None else float(loss.detach())
    assert float(loss.detach()) < 0.7 * first
    mu, _ = m.encode_strands(rel[:4])
    assert m.decode_strands(mu, torch.zeros(4, 3)).shape == (4, 100, 3)


def test_local_weight_adds_the_segment_vector_loss():
    torch.manual_seed(0)
    cfg = StrandVAEConfig(hidden=16, local_weight=0.5)
    model = StrandVAE(cfg)
    t = torch.linspace(0, 1, 100)
    strands = torch.stack([torch.stack([0.01 * torch.sin(6 * t + k), -0.2 * t, 0 * t], -1)
                           for k in range(4)])  # fmt: skip
    code = model.represent(strands)
    code_hat, mu, logvar = model(code)
    with_local = strand_vae_loss(cfg, code_hat, code, mu, logvar, model)
    cfg.local_weight = 0.0
    without = strand_vae_loss(cfg, code_hat, code, mu, logvar, model)
    assert "local_mm" not in without and with_local["local_mm"] > 0
    zero = torch.zeros(4, 3)
    expected = (model.strands_of(code_hat, zero).diff(dim=1)
                - model.strands_of(code, zero).diff(dim=1)).norm(dim=-1).mean() * 1000  # fmt: skip
    torch.testing.assert_close(with_local["local_mm"], expected, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(with_local["total"] - without["total"], 0.5 * expected,
                               rtol=1e-4, atol=1e-5)  # fmt: skip
