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


class _StraightStrands:
    """A strand decoder stand-in: latent channels 0-2 are the direction of a
    straight 10 cm strand (the penetration term only needs ``decode_strands``)."""

    def decode_strands(self, z, roots):
        d = torch.nn.functional.normalize(z[..., :3], dim=-1)
        t = torch.linspace(0, 0.1, 100)
        return roots[..., None, :] + t[:, None] * d[..., None, :]


def test_sample_penetration_is_zero_outside_and_its_gradient_pulls_strands_out():
    import numpy as np

    from prior.hairstyle_vae import sample_penetration_mm
    from prior.head import GUIDE_RES, template_head

    head = template_head()
    guides = head.scalp(GUIDE_RES)
    texels = torch.from_numpy(np.argwhere(guides.mask))[::40]
    roots = torch.from_numpy(guides.positions[guides.mask]).float()[::40]
    normals = torch.from_numpy(guides.normals[guides.mask]).float()[::40]
    hair = torch.full((2, 1, 24, 32), -30.0)  # logits: all hair

    def maps(direction):
        m = torch.zeros(2, 64, 24, 32)
        m[:, :3, texels[:, 0], texels[:, 1]] = direction.T
        return m

    out = sample_penetration_mm(_StraightStrands(), maps(normals), hair, roots, texels, head.sdf)
    assert float(out) == 0.0
    inward = maps(-normals).requires_grad_(True)
    deep = sample_penetration_mm(_StraightStrands(), inward, hair, roots, texels, head.sdf)
    assert float(deep.detach()) > 10.0  # mm: 10 cm strands straight into the head
    bald = torch.full((2, 1, 24, 32), 30.0)  # bald texels grow nothing
    assert float(sample_penetration_mm(_StraightStrands(), inward.detach(), bald, roots, texels,
                                       head.sdf)) < 1e-6  # fmt: skip
    deep.backward()
    stepped = (inward - 0.5 * inward.grad / inward.grad.abs().max()).detach()
    assert float(sample_penetration_mm(_StraightStrands(), stepped, hair, roots, texels,
                                       head.sdf)) < float(deep.detach())  # fmt: skip


def test_forward_decodes_random_samples_of_the_batch_posterior_alongside():
    m = HairstyleVAE(TINY).train()
    maps = torch.randn(3, 64, 24, 32)
    bald = torch.zeros(3, 1, 24, 32)
    scalp = torch.ones(24, 32)
    g = torch.Generator().manual_seed(0)
    m_hat, b_hat, mu, logvar = m(maps, bald, scalp, generator=g, sample_eps=torch.zeros(2, 16))
    assert m_hat.shape == (5, 64, 24, 32) and b_hat.shape == (5, 1, 24, 32) and mu.shape == (3, 16)
    # eps = 0 decodes the batch's mean posterior code
    mean_map, _ = m.decode(mu.detach().mean(0, keepdim=True))
    assert torch.allclose(m_hat[3], mean_map[0], atol=1e-5)
    with pytest.raises(ValueError, match="at least 2"):
        m(maps[:1], bald[:1], scalp, sample_eps=torch.zeros(2, 16))
