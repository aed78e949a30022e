"""Heuristic refinement (prior.refine): penetration, noise, wisps, duplication."""

import numpy as np
import pytest
import torch

from prior import GroomfitError
from prior.densify import upsample
from prior.head import DENSE_RES
from prior.refine import (
    L_BAR,
    RefineConfig,
    correct_penetration,
    duplicate,
    form_wisps,
    frequency_noise,
    kmeans,
    penetration_permille,
    refine,
)
from prior.strands import Strands


@pytest.fixture(scope="module")
def scalp(head):
    s = head.scalp(DENSE_RES)
    pos, nrm, uv = s.roots()
    return torch.from_numpy(pos), torch.from_numpy(nrm), torch.from_numpy(uv)


@pytest.fixture(scope="module")
def dense(head):
    """A small dense groom: every 20th texel of a bilinear-upsampled synthetic groom."""
    from prior.synth import generate

    g = generate("long_wavy", 1001, roots="guide")
    return upsample(g.strands, head=head)[::20]


def tangent(normal: torch.Tensor) -> torch.Tensor:
    """A unit tangent per normal, pointing down the head (towards -y) where possible."""
    down = torch.tensor([0.0, -1.0, 0.0]).expand_as(normal)
    t = down - (down * normal).sum(-1, keepdim=True) * normal
    return t / t.norm(dim=-1, keepdim=True).clamp(min=1e-9)


def test_penetration_permille_counts_vertices_and_strands(head, scalp):
    pos, nrm, _ = scalp
    s = torch.linspace(0, 0.03, 100)[None, :, None]
    out = pos[:10, None] + 0.0002 * nrm[:10, None] + s * nrm[:10, None]
    inside = pos[10:20, None] - 0.0002 * nrm[10:20, None] - s * nrm[10:20, None]
    pts = torch.cat([out, inside])
    assert penetration_permille(pts, head) == pytest.approx(500.0)
    assert penetration_permille(Strands(pts), head, per="strand") == pytest.approx(500.0)
    # a strand with a single vertex inside counts fully per strand, 1/99 per vertex
    one = out[:1].clone()
    one[0, 50] = pos[0] - 0.01 * nrm[0]
    assert penetration_permille(one, head) == pytest.approx(1000 / 99)
    assert penetration_permille(one, head, per="strand") == pytest.approx(1000.0)
    assert penetration_permille(torch.zeros(0, 100, 3), head) == 0.0


def test_penetration_correction_fixes_dipping_strands_and_removes_hopeless_ones(head, scalp):
    pos, nrm, _ = scalp
    g = torch.Generator().manual_seed(0)
    pick = torch.randperm(len(pos), generator=g)[:600]
    p, n = pos[pick].double(), nrm[pick].double()
    t = tangent(n)
    s = torch.linspace(0, 1, 100, dtype=torch.float64)[None, :, None]
    # leave the scalp, then dive into the head: a 10 cm strand 20 degrees into the surface
    dive = torch.nn.functional.normalize(t - 0.36 * n, dim=-1)
    lift = 0.004 * torch.sin(np.pi * s.clamp(max=0.1) / 0.1)
    bad = p[:, None] + 2e-4 * n[:, None] + 0.10 * s * dive[:, None] + lift * n[:, None]
    # hopeless: the root 3 cm deep in the head, a 1 cm strand
    deep = p[:50, None] - 0.03 * n[:50, None] + 0.01 * s * t[:50, None]
    # fine: straight out of the scalp
    fine = p[:50, None] + 2e-4 * n[:50, None] + 0.05 * s * n[:50, None]
    pts = torch.cat([bad, deep, fine]).float()
    before = penetration_permille(pts, head)
    assert before > 100
    fixed, keep, report = correct_penetration(pts, head)
    assert report["removed"] == int((~keep).sum()) and report["strands"] == len(pts)
    assert not keep[600:650].any()  # every hopeless strand is removed
    assert keep[650:].all() and torch.equal(fixed[650:], pts[650:])  # fine ones untouched
    assert keep[:600].float().mean() > 0.95  # nearly all dipping strands are fixed
    assert report["bent"] >= 600
    assert penetration_permille(fixed[keep], head) == 0.0
    # roots stay, segment lengths are kept
    assert torch.equal(fixed[:, 0], pts[:, 0])
    seg = lambda x: (x[:, 1:] - x[:, :-1]).norm(dim=-1)  # noqa: E731
    assert torch.allclose(seg(fixed[:600]), seg(pts[:600]), atol=2e-6)
    # the fixed strands still go where they went, only outside: the tips move a few cm at most
    assert (fixed[:600, -1] - pts[:600, -1]).norm(dim=-1).median() < 0.05


def test_noise_and_wisps_off_leave_strands_unchanged(dense):
    cfg = RefineConfig(noise=0.0, wisps=0, stickiness=0.5, duplicates=1, penetration=False)
    out, report = refine(dense, cfg)
    assert torch.equal(out.points, dense.points) and torch.equal(out.root_uv, dense.root_uv)
    assert report["strands"] == len(dense) and report["wisps"] == 0
    cfg = RefineConfig(noise=0.0, wisps=30, stickiness=0.0, duplicates=1, penetration=False)
    assert torch.equal(refine(dense, cfg)[0].points, dense.points)
    # with duplication the first copy is the input, the others differ
    cfg = RefineConfig(noise=0.0, wisps=0, duplicates=6, penetration=False)
    out, _ = refine(dense, cfg)
    assert len(out) == 6 * len(dense)
    assert torch.equal(out.points[: len(dense)], dense.points)
    assert not torch.equal(out.points[len(dense) : 2 * len(dense)], dense.points)


def test_frequency_noise_keeps_roots_and_scales_with_the_noise(dense):
    p = dense.points
    assert frequency_noise(p, 0.0) is p
    small, large = frequency_noise(p, 0.02, 1), frequency_noise(p, 0.2, 1)
    assert torch.equal(small[:, 0], p[:, 0]) and torch.equal(large[:, 0], p[:, 0])
    d_small = (small - p).norm(dim=-1).mean()
    d_large = (large - p).norm(dim=-1).mean()
    assert 0 < d_small < d_large and 5 < float(d_large / d_small) < 20
    # deterministic by seed, different across seeds
    assert torch.equal(frequency_noise(p, 0.05, 3), frequency_noise(p, 0.05, 3))
    assert not torch.equal(frequency_noise(p, 0.05, 3), frequency_noise(p, 0.05, 4))
    # a mild noise keeps strand lengths within a few per cent
    ratio = Strands(frequency_noise(p, 0.05, 1)).lengths() / dense.lengths()
    assert (ratio - 1).abs().median() < 0.05
    with pytest.raises(GroomfitError):
        frequency_noise(p, -0.1)


def test_kmeans_finds_separated_blobs():
    g = torch.Generator().manual_seed(0)
    centres = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    x = torch.cat([c + 0.05 * torch.randn(200, 3, generator=g) for c in centres])
    labels, found = kmeans(x, 3, 0)
    truth = torch.arange(3).repeat_interleave(200)
    # each found cluster is one blob
    for k in range(3):
        assert torch.unique(truth[labels == k]).numel() == 1
    assert torch.cdist(found, centres).min(0).values.max() < 0.05
    assert torch.equal(kmeans(x, 3, 0)[0], labels)


def test_wisps_tighten_clusters_beyond_l_bar_but_not_at_the_root(dense):
    p = dense.points
    out, labels = form_wisps(p, 40, 0.5, generator=7)
    assert labels is not None and int(labels.max()) + 1 == 40
    assert torch.equal(out[:, 0], p[:, 0])  # roots stay

    def spread(x):
        """``(100,)`` mean distance to the cluster's mean strand, per vertex."""
        centre = torch.zeros(40, 100, 3).index_add_(0, labels, x)
        centre = centre / torch.bincount(labels, minlength=40)[:, None, None]
        return (x - centre[labels]).norm(dim=-1).mean(0)

    arc = torch.cat([torch.zeros(len(p), 1), (p[:, 1:] - p[:, :-1]).norm(dim=-1).cumsum(1)], 1)
    beyond = arc.median(0).values > L_BAR
    near = arc.median(0).values < 0.2 * L_BAR
    before, after = spread(p), spread(out)
    assert torch.allclose(after[0], before[0])
    ratio = after / before
    assert (ratio[beyond] < 0.95).all() and ratio[-1] < 0.6  # tighter and tighter to the tips
    assert (ratio[near] > 0.9).all()
    # stronger stickiness clumps more; skipped when w = 0 or s = 0
    stronger = spread(form_wisps(p, 40, 2.0, generator=7)[0])
    assert (stronger[beyond] <= after[beyond] + 1e-6).all()
    assert form_wisps(p, 0, 0.5)[0] is p and form_wisps(p, 10, 0.0)[1] is None
    # deterministic by seed
    assert torch.equal(form_wisps(p, 40, 0.5, generator=7)[0], out)


def test_duplication_multiplies_and_keeps_roots_on_the_scalp(dense, head):
    p, uv = dense.points, dense.root_uv
    out, out_uv = duplicate(p, uv, 6, noise=0.02, generator=1, head=head)
    n = len(p)
    assert out.shape == (6 * n, 100, 3) and out_uv.shape == (6 * n, 2)
    assert torch.equal(out[:n], p) and torch.equal(out_uv[:n], uv)
    # roots jittered within their dense texel, still on the scalp (0.2 mm above it)
    h, w = DENSE_RES
    shift = (out_uv[n:] - uv.repeat(5, 1)).abs()
    assert (shift[:, 0] <= 0.5 / w + 1e-6).all() and (shift[:, 1] <= 0.5 / h + 1e-6).all()
    assert shift.max() > 0.3 / w
    sd = head.sdf(out[n:, 0])
    assert sd.abs().max() < 1e-3
    moved = (out[n:, 0] - p.repeat(5, 1, 1)[:, 0]).norm(dim=-1)
    assert 0 < moved.median() < 0.003
    # the copies vary a little in shape
    disp = out[n:] - out[n:, :1]
    base = (p - p[:, :1]).repeat(5, 1, 1)
    dev = (disp - base).norm(dim=-1).mean(1)
    assert (dev > 0).all() and dev.median() < 0.01
    # without root UVs the roots are mapped to their texel first
    out2, uv2 = duplicate(p, None, 2, noise=0.0, generator=1, head=head)
    assert len(out2) == 2 * n and uv2.shape == (2 * n, 2)
    assert (head.sdf(out2[:, 0]).abs() < 1e-3).all()


def test_refine_pipeline_is_seeded_and_penetration_free(dense, head):
    cfg = RefineConfig(noise=0.1, wisps=20, stickiness=0.3, duplicates=3, seed=5)
    stages = []
    a, report = refine(dense, cfg, head, progress=lambda s, t, n: stages.append((s, n)))
    b, _ = refine(dense, cfg, head)
    assert torch.equal(a.points, b.points) and torch.equal(a.root_uv, b.root_uv)
    c, _ = refine(dense, RefineConfig(noise=0.1, wisps=20, stickiness=0.3, duplicates=3, seed=6))
    assert not torch.equal(a.points[: len(c)], c.points[: len(a)])
    assert [s for s, _ in stages] == ["noise", "wisps", "duplicate", "penetration"]
    assert report["strands"] == len(a) == 3 * len(dense) - report["removed_penetrating"]
    assert report["penetration_permille_after"] == 0.0
    assert penetration_permille(a, head) == 0.0
    assert set(report["seconds"]) == {"noise", "wisps", "duplicate", "penetration"}
    with pytest.raises(GroomfitError):
        refine(dense, RefineConfig(duplicates=0))
    with pytest.raises(GroomfitError):
        refine(dense, RefineConfig(noise=float("nan")))
