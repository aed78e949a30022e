"""prior.freq_pca: the PCA prior encodes held-out grooms better than its mean."""

import torch

from prior.registry import load_prior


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
