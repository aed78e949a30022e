import pytest
import torch

from prior.hairstyle_vae import HairstyleVAE, HairstyleVAEConfig, hairstyle_vae_loss

TINY = HairstyleVAEConfig(latent=16, wide=16, narrow=8)


def test_table7_shapes():
    m = HairstyleVAE(TINY)
    maps = torch.randn(3, 64, 24, 32)
    bald = (torch.rand(3, 1, 24, 32) > 0.8).float()
    scalp = torch.ones(24, 32)
    mu, logvar = m.encode(maps, bald, scalp)
    assert mu.shape == (3, 16) and logvar.shape == (3, 16)
    lm, b = m.decode(mu)
    assert lm.shape == (3, 64, 24, 32) and b.shape == (3, 1, 24, 32)
    # resolutions 24x32 -> 12x16 -> 6x8 -> 3x4 -> 1x1, and back
    x = torch.cat([maps, bald], 1)
    sizes = []
    for stage in m.down:
        x = stage(x)
        sizes.append(tuple(x.shape[-2:]))
    assert sizes == [(12, 16), (6, 8), (3, 4)]
    assert m.to_code(x).shape[-2:] == (1, 1)
    with pytest.raises(ValueError):
        m.encode(torch.zeros(1, 63, 24, 32), torch.zeros(1, 1, 24, 32), scalp)
    with pytest.raises(ValueError):
        m.decode(torch.zeros(2, 15))


def test_loss_masks_off_scalp_and_bald_texels():
    m = HairstyleVAE(TINY)
    maps = torch.randn(2, 64, 24, 32)
    bald = torch.zeros(2, 1, 24, 32)
    bald[:, :, :5] = 1.0
    scalp = torch.zeros(24, 32)
    scalp[2:20, 4:28] = 1
    mu = torch.zeros(2, 16)
    wrong = maps.clone()
    wrong[:, :, :2] += 5.0  # off the scalp: ignored
    wrong[:, :, 2:5] += 5.0  # bald: ignored
    logits = torch.where(bald > 0.5, 30.0, -30.0)
    logits[:, :, :2] = -logits[:, :, :2]  # wrong off the scalp: ignored
    loss = hairstyle_vae_loss(TINY, m, wrong, logits, maps, bald, scalp, mu, torch.zeros(2, 16))
    assert float(loss["latent_map"]) == pytest.approx(0.0, abs=1e-6)
    assert float(loss["baldness"]) == pytest.approx(0.0, abs=1e-6)
    flipped = logits.clone()
    flipped[:, :, 10] = -flipped[:, :, 10]
    assert (
        float(
            hairstyle_vae_loss(TINY, m, maps, flipped, maps, bald, scalp, mu, torch.zeros(2, 16))[
                "baldness"
            ]
        )
        > 0.1
    )
    wrong[:, :, 10] += 1.0
    assert (
        float(
            hairstyle_vae_loss(TINY, m, wrong, logits, maps, bald, scalp, mu, torch.zeros(2, 16))[
                "latent_map"
            ]
        )
        > 0
    )
