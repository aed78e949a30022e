"""prior.model.GroomPrior with the shipped weights: samples are grooms on the
head, and out_of_head bends the guides that cut into it."""

import numpy as np
import pytest
import torch

from prior.weights import WEIGHTS_DIR

pytestmark = pytest.mark.skipif(
    not (WEIGHTS_DIR / "hairstyle_vae.safetensors").exists(), reason="no shipped weights yet"
)


def test_samples_are_grooms_on_the_head(head):
    from prior.model import GroomPrior

    prior = GroomPrior.load()
    with torch.no_grad():
        g = prior.decode(prior.sample(seed=0, count=4))
    pts = g.strands[g.present].numpy()
    assert len(pts) > 100 and np.isfinite(pts).all()
    lengths = np.linalg.norm(np.diff(pts, axis=1), axis=-1).sum(1)
    assert 0.003 < np.median(lengths) < 1.5
    inside = head.mesh.contains(pts.reshape(-1, 3)[::7])
    # As decoded, the shipped hairstyle-VAE (trained with the mixed grooms'
    # flat roots and bare patches) puts about a tenth of the sample vertices
    # inside the head (docs/prior.md, "Samples"; the goal is 1 %); codes drawn
    # from N(0, I) instead of the training codes' Gaussian put 17.7 % there.
    assert inside.mean() < 0.15
    # what `groomfit sample` writes: bent out of the head
    written, _ = g.out_of_head(head)
    out = written.strands[written.present].numpy()
    assert head.mesh.contains(out.reshape(-1, 3)[::7]).mean() < 0.01


def test_out_of_head_bends_guides_and_keeps_roots_and_segments(head):
    from prior.model import GroomPrior

    prior = GroomPrior.load()
    with torch.no_grad():
        raw = prior.decode(prior.sample(seed=3))  # seed 3 grazes the head with many guides
    fixed, report = raw.out_of_head(prior.head)
    on = raw.present[0]
    assert report["bent"] > 20 and torch.equal(fixed.present, raw.present)
    assert torch.equal(fixed.strands[0, :, 0], raw.strands[0, :, 0])  # roots stay
    seg = lambda s: (s[:, 1:] - s[:, :-1]).norm(dim=-1)  # noqa: E731
    assert torch.allclose(seg(fixed.strands[0][on]), seg(raw.strands[0][on]), atol=1e-6)
    inside = lambda s: head.mesh.contains(s[0][on][:, 1:].reshape(-1, 3).numpy()).mean()  # noqa: E731
    assert inside(raw.strands) > 0.05 and inside(fixed.strands) < 0.01


def test_refined_codes_decode_closer_to_the_guides():
    from prior.model import GroomPrior

    prior = GroomPrior.load()
    with torch.no_grad():
        g = prior.decode(prior.sample(seed=2))
        # guides no sample makes: every strand 1.5 times as long, as real hair often is
        roots = g.strands[:, :, :1]
        strands, present = roots + 1.5 * (g.strands - roots), g.present
        plain = prior.encode(strands, present)
        assert torch.equal(prior.encode(strands, present, refine=0), plain)
        refined = prior.encode(strands, present, refine=40)
        before = float(prior.guide_error_mm(plain, strands, present)[0])
        after = float(prior.guide_error_mm(refined, strands, present)[0])
    assert refined.shape == plain.shape and torch.isfinite(refined).all()
    assert after < 0.9 * before, (before, after)
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="refine must be"):
            prior.encode(strands, present, refine=bad)


def test_refine_code_never_returns_a_worse_code():
    from prior.model import GroomPrior

    prior = GroomPrior.load()
    prior.refine_lr = 50.0  # steps far too large: every one of them makes things worse
    with torch.no_grad():
        g = prior.decode(prior.sample(seed=4))
        h = prior.encode(g.strands, g.present)
        out = prior.refine_code(h, g.strands, g.present, steps=3)
    torch.testing.assert_close(out, h)
