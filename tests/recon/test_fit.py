"""recon.fit and its stages: the reconstruction end to end on a tiny rendered
capture -- outputs, loss decrease, checkpoint/resume equality, modes, another
prior, candidate ranking, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from prior import GroomfitError
from prior.refine import RefineConfig
from recon import stages
from recon.config import preset_config
from recon.fit import STAGES, reconstruct
from recon.objective import candidate_score
from tests.conftest import tiny_capture


def _tiny_config(**kw):
    base = dict(
        candidates=3, bank=False, hairstyle_steps=6, strand_steps=6,
        checkpoint_every=2, coverage_pixels=200, point_stride=9, interpolate=0, max_image_size=96, report=False,
        grow=False, dense_steps=0,
        refine=RefineConfig(noise=0.0, wisps=0, duplicates=1, penetration=False),
    )  # fmt: skip
    base.update(kw)
    return preset_config("fast", **base)


@pytest.fixture(scope="module")
def full_run(capture, tmp_path_factory):
    out = tmp_path_factory.mktemp("fit") / "out"
    # Start from the mean code: on this 96-px capture the best of a few prior
    # samples can already sit where the drift penalty balances the image loss,
    # and six steps then only wander around it (the candidate search is
    # covered by the command tests in tests/apps).
    cfg = _tiny_config(report=True, interpolate=2, candidates=0)
    return reconstruct(capture, out, cfg, progress=False)


def test_reconstruct_writes_every_output(full_run):
    from safetensors.torch import load_file

    from prior.formats import read_curves

    out = full_run.out_dir
    for name in ("groom.usd", "guides.usd", "groom.data", "codes.safetensors", "metrics.json",
                 "report.html", "head_transform.json"):  # fmt: skip
        assert (out / name).is_file(), name
    assert len(list((out / "orient").glob("*_orient.npy"))) == 6
    groom = read_curves(out / "groom.data")
    assert len(groom) == full_run.strands > 1000
    assert np.isfinite(groom.points).all()
    codes = load_file(str(out / "codes.safetensors"))
    assert codes["h"].shape == (1, 512)
    assert codes["latent_map"].shape == (1, 64, 24, 32)
    assert codes["baldness"].shape == (1, 1, 24, 32)
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["stages"]) == set(STAGES)
    assert len(m["views"]) == 6
    assert m["strands"] == full_run.strands == m["carve"]["strands"] - m["carve"]["dropped"]


def test_fit_lowers_the_loss_and_lands_in_the_masks(full_run):
    h = full_run.metrics["history"]
    assert h["hairstyle"][-1] < h["hairstyle"][0]
    assert h["strands"][-1] < h["strands"][0]
    assert np.mean([v["mask_iou"] for v in full_run.metrics["views"]]) > 0.4


def test_groom_is_in_the_capture_frame(full_run, capture):
    from prior.formats import read_curves

    gt = read_curves(next((capture / "gt").glob("groom.*"))).points
    pred = read_curves(full_run.paths["groom_data"]).points
    # same place and size as the truth (the capture frame is a random similarity)
    assert np.linalg.norm(pred.mean(0) - gt.mean(0)) < 0.3 * np.ptp(gt, axis=0).max()
    assert 0.5 < np.ptp(pred, axis=0).max() / np.ptp(gt, axis=0).max() < 2.0


def test_resume_after_an_interrupt_equals_an_uninterrupted_run(capture, tmp_path):
    # with the geometry stage (its checkpoint is read back, not recomputed) and
    # the strands grown through it
    cfg = _tiny_config(geometry=True, grow=True)
    a = reconstruct(capture, tmp_path / "a", cfg, progress=False)
    assert (tmp_path / "a" / "geometry" / "lines.ply").is_file()
    assert a.metrics["geometry"]["points"] > 0 and a.metrics["geometry"]["voxels"] > 0
    # stage 5c fits the grown strands the masks carve into them, then drops
    # what they still carve away
    snap, carve = a.metrics["snap"], a.metrics["carve"]
    assert a.metrics["growth"]["strands"] == snap["strands"] == carve["strands"]
    assert carve["strands"] == a.strands + carve["dropped"]
    assert 0 < snap["fitted"] < snap["strands"] and snap["steps"] == 30
    assert a.strands > 0 and carve["dropped_fraction"] < 0.5
    assert {"line", "volume"} <= set(a.metrics["final_terms"])
    # a view's loss discounts it only as far as its mask disagrees with the hull
    from recon.losses import robust_view_mean, robust_weights

    agreement = a.metrics["geometry"]["view_agreement"]
    losses = torch.tensor(a.metrics["final_terms"]["view_losses"], dtype=torch.float64)
    assert len(agreement) == len(losses)
    assert min(agreement) > 0.3  # a clean render: every mask agrees with the others
    trust = robust_weights(1.0 - torch.tensor(agreement, dtype=torch.float64))
    expected = robust_view_mean(losses, trust=trust)[1]
    assert a.metrics["final_terms"]["view_weights"] == pytest.approx(expected.tolist(), abs=2e-3)

    def stop(stage, step):
        if stage == "strands" and step == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        reconstruct(capture, tmp_path / "b", cfg, progress=False, on_step=stop)
    state = json.loads((tmp_path / "b" / "checkpoints" / "state.json").read_text())
    assert state["stage"] == "strands" and state["step"] == 4
    assert "hairstyle" in state["done"] and "strands" not in state["done"]
    with pytest.raises(GroomfitError, match="--resume"):
        reconstruct(capture, tmp_path / "b", cfg, progress=False)
    with pytest.raises(GroomfitError, match="other settings"):
        reconstruct(capture, tmp_path / "b", cfg.with_values(seed=1), resume=True,
                    progress=False)  # fmt: skip
    b = reconstruct(capture, tmp_path / "b", cfg, resume=True, progress=False)
    assert (tmp_path / "a" / "groom.data").read_bytes() == (
        tmp_path / "b" / "groom.data"
    ).read_bytes()
    assert a.metrics["history"] == b.metrics["history"]
    assert (tmp_path / "a" / "geometry" / "lines.ply").read_bytes() == (
        tmp_path / "b" / "geometry" / "lines.ply"
    ).read_bytes()


def test_prior_free_and_hairstyle_only_modes(capture, tmp_path):
    from safetensors.torch import load_file

    # growing strands needs the geometry stage, not its 3D terms; the report then
    # shows its volume and line field in every view
    cfg = _tiny_config(prior="none", grow=True, report=True)
    pts = reconstruct(capture, tmp_path / "p", cfg, progress=False)
    assert (tmp_path / "p" / "geometry" / "lines.ply").is_file()
    pictures = sorted((tmp_path / "p" / "report").glob("*_line_field.jpg"))
    assert len(pictures) == len(pts.metrics["views"]) > 0
    assert pts.metrics["growth"]["strands"] == pts.strands + pts.metrics["carve"]["dropped"]
    assert "line" not in pts.metrics["final_terms"]
    assert "strands" in pts.metrics["history"] and "hairstyle" not in pts.metrics["history"]
    assert len(pts.metrics["history"]["strands"]) == round(6 * 3.125)  # the prior's step scale
    assert "h" not in load_file(str(pts.paths["codes"]))
    assert pts.metrics["prior"] == "none"
    hs = reconstruct(capture, tmp_path / "h",
                     _tiny_config(mode="hairstyle", carve=1.0, snap_steps=0),
                     progress=False)  # fmt: skip
    assert "strands" not in hs.metrics["history"]
    # --carve 1 keeps every strand, --snap-steps 0 moves none
    assert hs.metrics["carve"] is None and hs.metrics["snap"] is None
    assert hs.strands > 1000 and pts.strands > 1000


def test_freq_pca_prior_reconstructs(capture, tmp_path):
    from prior.model import read_codes

    cfg = _tiny_config(prior="freq-pca", hairstyle_steps=4, strand_steps=4)
    r = reconstruct(capture, tmp_path / "pca", cfg, progress=False)
    assert r.metrics["prior"] == "freq-pca" and r.strands > 1000
    assert len(r.metrics["history"]["strands"]) == 4
    codes, meta = read_codes(r.paths["codes"])
    assert meta["prior"] == "freq-pca" and codes["h"].shape == (1, 64)
    assert codes["latent_map"].shape == (1, 64, 24, 32)


def test_candidates_are_ranked_by_coverage_as_much_as_by_spill(tmp_path):
    """Long hair: a short groom inside every mask must not beat a long one
    that spills a little (the fitting loss alone prefers the short one)."""
    from prior.model import GroomPrior
    from prior.synth import generate
    from recon.capture import load_capture

    cap = load_capture(tiny_capture(tmp_path / "cap", "long_straight", 3, 1500, views=6))
    cfg = _tiny_config(interpolate=2)
    views = stages.load_views(cap, cfg.run.max_image_size)
    orient = stages.orientations(views, tmp_path / "o" / "orient")
    align = stages.alignment(cap, tmp_path / "o", cfg.run.seed)
    prior = GroomPrior.load()
    objective = stages.objective(views, orient, align, prior.head, cfg)
    truth = generate("long_straight", 3, roots="guide").strands.points
    roots = truth[:, :1]
    spilled = torch.cat([roots, truth[:, 1:] + torch.tensor([0.05, 0.0, 0.0])], 1)  # 5 cm aside
    short = roots + 0.3 * (truth - roots)  # 30 % of the length
    present = torch.ones(len(truth), dtype=torch.bool)
    loss = {k: float(objective(v, present)[0]) for k, v in
            [("truth", truth), ("spilled", spilled), ("short", short)]}  # fmt: skip
    score = {k: candidate_score(objective, v, present) for k, v in
             [("truth", truth), ("spilled", spilled), ("short", short)]}  # fmt: skip
    assert loss["short"] < loss["spilled"]  # the bias the ranking corrects
    assert score["truth"] < score["spilled"] < score["short"]
    assert candidate_score(objective, truth, torch.zeros_like(present)) == float("inf")


def test_bad_inputs(tmp_path, capture):
    with pytest.raises(GroomfitError):
        reconstruct(tmp_path / "missing", tmp_path / "out", _tiny_config(), progress=False)
    with pytest.raises(GroomfitError, match="mode"):
        preset_config("fast", mode="magic")
    with pytest.raises(GroomfitError, match="--prior none"):
        preset_config("fast", mode="points")
    with pytest.raises(GroomfitError, match="unknown prior 'magic'"):
        preset_config("fast", prior="magic")
    with pytest.raises(GroomfitError, match="upsample must be one of nearest, bilinear, neural"):
        preset_config("fast", upsample="bicubic")
    with pytest.raises(GroomfitError, match="no hairstyle code"):
        reconstruct(capture, tmp_path / "hn", _tiny_config(prior="none", mode="hairstyle"),
                    progress=False)  # fmt: skip
    assert not (tmp_path / "hn").exists()  # refused before the output folder was made
    with pytest.raises(GroomfitError, match="preset"):
        preset_config("slow")
    with pytest.raises(GroomfitError, match="unknown device"):
        _tiny_config(device="foo")
    with pytest.raises(GroomfitError, match="seed"):
        _tiny_config(seed=-1)
    if not torch.cuda.is_available():
        with pytest.raises(GroomfitError, match="CUDA"):
            _tiny_config(device="cuda")
    afile = tmp_path / "file"
    afile.write_text("x")
    with pytest.raises(GroomfitError, match="not a folder"):
        reconstruct(capture, afile, _tiny_config(), progress=False)
    with pytest.raises(GroomfitError, match="capture folder"):
        reconstruct(capture, capture, _tiny_config(), progress=False)


def test_a_fresh_start_clears_old_outputs_and_bad_input_leaves_them(capture, tmp_path):
    out = tmp_path / "run"
    reconstruct(capture, out, _tiny_config(report=True), progress=False)
    assert (out / "report.html").is_file()
    with pytest.raises(GroomfitError):  # a bad capture changes nothing in out/
        reconstruct(tmp_path / "missing", out, _tiny_config(), overwrite=True, progress=False)
    assert (out / "report.html").is_file() and (out / "checkpoints" / "state.json").is_file()
    (out / "checkpoints" / "state.json").unlink()  # even without checkpoints: no stale reuse
    reconstruct(capture, out, _tiny_config(report=False), overwrite=True, progress=False)
    assert not (out / "report.html").exists() and not (out / "report").exists()
    assert (out / "groom.usd").is_file()


def test_stage_5b_steps_aside_where_the_line_field_cannot_be_made(tmp_path):
    """On by default, growing strands needs 3 views that agree on a point: with two
    the fit goes on without it and says so; --geometry, asked for by name, fails."""
    from tests.conftest import tiny_capture

    two = tiny_capture(tmp_path / "two", "bob", 3, 800, views=2)
    with pytest.warns(UserWarning, match="stage 5b is skipped"):
        run = reconstruct(two, tmp_path / "out", _tiny_config(grow=True), progress=False)
    assert any("stage 5b is skipped" in w for w in run.metrics["warnings"])
    assert run.metrics.get("growth") is None and run.strands > 0
    assert not (tmp_path / "out" / "geometry").exists()
    with pytest.raises(GroomfitError, match="at least 3"):
        reconstruct(two, tmp_path / "geo", _tiny_config(geometry=True), progress=False)


def test_the_screened_hairstyle_choice_scores_the_best_few_on_every_view(capture, tmp_path):
    """Coarse to fine: every candidate on 2 spread views, the best 5 of those
    on all 6; the winner is the full-scoring best of the 5 kept."""
    from prior.model import GroomPrior
    from recon.capture import load_capture
    from recon.objective import spread_views

    cap = load_capture(capture)
    cfg = _tiny_config()
    views = stages.load_views(cap, cfg.run.max_image_size)
    objective = stages.objective(views, stages.orientations(views, tmp_path / "orient"),
                                 stages.alignment(cap, tmp_path, cfg.run.seed),
                                 GroomPrior.load().head, cfg)  # fmt: skip
    prior = GroomPrior.load()
    codes = prior.hairstyle_candidates(0, 20)
    best, full = stages.choose_hairstyle(prior, objective, codes)
    assert np.isfinite(full).all() and best == int(np.argmin(full))
    pick, screened = stages.choose_hairstyle(prior, objective, codes, screen_views=2, screen_keep=5)
    few = objective.with_views(spread_views([v.camera for v in objective.views], 2))
    with torch.no_grad():
        decoded = prior.decode_hairstyle(codes)
        rough = [candidate_score(few, s, p) for s, p in zip(decoded.strands, decoded.present,
                                                            strict=True)]  # fmt: skip
    kept = set(np.argsort(rough, kind="stable")[:5].tolist())
    assert {i for i, s in enumerate(screened) if np.isfinite(s)} == kept
    assert all(screened[i] == pytest.approx(full[i], rel=1e-6) for i in kept)
    assert pick == min(kept, key=lambda i: full[i])
    # 0 views, or keeping every candidate, is the full scoring
    assert stages.choose_hairstyle(prior, objective, codes, 0, 5) == (best, full)


def test_views_weighted_by_mask_agreement(capture, tmp_path):
    """With the masks' agreement a view's loss discounts it only as far as the
    others contradict its mask (trust: robust weights of 1 - agreement);
    without it, or with --view-weights loss, the losses alone weight the views."""
    from prior.model import GroomPrior
    from recon.capture import load_capture
    from recon.losses import robust_view_mean, robust_weights

    cap = load_capture(capture)
    cfg = _tiny_config()
    views = stages.load_views(cap, cfg.run.max_image_size)
    orient = stages.orientations(views, tmp_path / "orient")
    align = stages.alignment(cap, tmp_path, cfg.run.seed)
    prior = GroomPrior.load()
    agreement = np.array([0.9, 0.85, 0.3, 0.9, 0.88, 0.92])  # view 2: a wrong mask
    obj = stages.objective(views, orient, align, prior.head, cfg, agreement=agreement)
    trust = robust_weights(torch.tensor(1.0 - agreement)).float()
    assert torch.allclose(obj.view_trust, trust) and float(trust[2]) < 0.5
    with torch.no_grad():
        g = prior.decode_hairstyle(prior.hairstyle_candidates(0, 1))
        strands, present = g.strands[0], g.present[0]
        _, terms = obj(strands, present)
        losses = torch.tensor(terms["view_losses"])
        expected = robust_view_mean(losses, trust=trust)[1]
        assert terms["view_weights"] == pytest.approx(expected.tolist(), abs=1e-3)
        assert torch.equal(obj.with_views([1, 2]).view_trust, trust[[1, 2]])
        by_loss = stages.objective(views, orient, align, prior.head,
                                   cfg.with_values(view_weights="loss"), agreement=agreement)  # fmt: skip
        assert by_loss.view_trust is None
        plain = robust_view_mean(losses)[1]
        assert by_loss(strands, present)[1]["view_weights"] == pytest.approx(plain.tolist(),
                                                                             abs=1e-3)  # fmt: skip
    assert stages.objective(views, orient, align, prior.head, cfg).view_trust is None
    with pytest.raises(GroomfitError, match="view trusts"):
        stages.objective(views, orient, align, prior.head, cfg, agreement=agreement[:4])
