"""The shipped weights: they load, decode plausibly and report their metrics."""

import json

import numpy as np
import pytest
import torch

from apps.cli import main
from prior.weights import WEIGHTS_DIR

pytestmark = pytest.mark.skipif(
    not (WEIGHTS_DIR / "hairstyle_vae.safetensors").exists(), reason="no shipped weights yet"
)


def test_manifest_matches_the_files():
    from prior.train.loop import sha256

    manifest = json.loads((WEIGHTS_DIR / "manifest.json").read_text())
    for network in ("strand-vae", "hairstyle-vae"):
        entry = manifest[network]
        assert sha256(WEIGHTS_DIR / entry["file"]) == entry["sha256"]
        assert entry["metrics"] and entry["config"] and entry["data"]["categories"]
    assert sum(p.stat().st_size for p in WEIGHTS_DIR.glob("*.safetensors")) < 50e6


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
    assert inside.mean() < 0.05


def test_sample_bends_guides_out_of_the_head(head, tmp_path, capsys):
    from prior.formats import read_curves
    from prior.model import GroomPrior
    from prior.strands import Strands

    prior = GroomPrior.load()
    with torch.no_grad():
        raw = prior.decode(prior.sample(seed=3))  # seed 3 grazes the head with many guides
    fixed, report = raw.out_of_head(prior.head)
    on = raw.present[0]
    assert report["bent"] > 20 and torch.equal(fixed.present, raw.present)
    assert torch.equal(fixed.strands[0, :, 0], raw.strands[0, :, 0])  # roots stay
    seg = lambda s: (s[:, 1:] - s[:, :-1]).norm(dim=-1)  # noqa: E731
    assert torch.allclose(seg(fixed.strands[0][on]), seg(raw.strands[0][on]), atol=1e-6)

    def inside(path):
        s = Strands.from_curves(read_curves(path)).points.numpy()
        return len(s), head.mesh.contains(s[:, 1:].reshape(-1, 3)).mean()

    assert main(["sample", "--seed", "3", "-o", str(tmp_path / "a.ply"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["bent_out_of_head"] == report["bent"]
    assert main(["sample", "--seed", "3", "--no-penetration", "-o", str(tmp_path / "b.ply")]) == 0
    (n_a, in_a), (n_b, in_b) = inside(tmp_path / "a.ply"), inside(tmp_path / "b.ply")
    assert n_a == n_b == int(on.sum())
    assert in_b > 0.05 and in_a < 0.01


def test_eval_prior_on_real_grooms(real_dev, capsys):
    assert (
        main(["eval", "prior", "--grooms", str(real_dev / "sintel" / "sintel_hair.tfx"), "--json"])
        == 0
    )
    m = json.loads(capsys.readouterr().out)
    assert m["strands"] == 228 and 0 < m["strand_vae_pos_err_mm"] < 20


def test_eval_prior_heldout_keys(capsys):
    assert main(["eval", "prior", "--per-category", "1", "--upsampler-per-category", "0",
                 "--json"]) == 0  # fmt: skip
    m = json.loads(capsys.readouterr().out)
    for k in ("strand_vae_pos_err_mm", "strand_vae_loc_err_mm", "hairstyle_vae_pos_err_mm",
              "hairstyle_vae_loc_err_mm", "baldness_iou", "messiness_rel_mm"):  # fmt: skip
        assert np.isfinite(m[k]), k
    from prior.synth import RECIPES

    assert m["grooms"] == len(RECIPES)


def test_eval_prior_reports_the_upsamplers_penetration(capsys, monkeypatch):
    import prior.evaluate as ev
    from prior.synth import RECIPES

    monkeypatch.setattr(ev, "RECIPES", {"centre_part": RECIPES["centre_part"]})  # keep it short
    assert main(["eval", "prior", "--per-category", "1", "--upsampler-per-category", "1",
                 "--json"]) == 0  # fmt: skip
    m = json.loads(capsys.readouterr().out)
    assert m["grooms"] == 1
    # a parting: bilinear blends across it, nearest does not, the upsampler mostly not
    assert m["bilinear_penetration_permille"] > m["upsampler_penetration_permille"] >= 0
    assert m["bilinear_penetration_permille"] > m["nn_penetration_permille"] >= 0


def test_interpolate_rejects_grooms_off_the_template_head(real_dev, tmp_path, capsys):
    groom = real_dev / "sintel" / "sintel_hair.tfx"  # another head, another frame
    assert main(["interpolate", "seed:1", str(groom), "-o", str(tmp_path / "i")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not on the template head" in err
    assert main(["interpolate", "seed:x", "seed:2", "-o", str(tmp_path / "i")]) == 2


def test_eval_prior_smooth_reads_coarse_curves_as_splines(tmp_path, capsys, head):
    from prior.formats import write_curves
    from prior.strands import Curves, resample_polylines
    from prior.synth import generate

    # a synthetic wavy groom stored as 21-vertex polylines, like harolongo.data
    pts = generate("shoulder_wavy", 1, roots=300, head=head).strands.points.numpy()
    coarse = resample_polylines(pts.reshape(-1, 3), np.full(len(pts), 100), 21)[0]
    path = tmp_path / "coarse.ply"
    write_curves(path, Curves(coarse.reshape(-1, 3), np.full(len(pts), 21)))
    errors = {}
    for extra in ([], ["--smooth"]):
        assert main(["eval", "prior", "--grooms", str(path), "--json", *extra]) == 0
        errors[bool(extra)] = json.loads(capsys.readouterr().out)["strand_vae_pos_err_mm"]
    # the straight segments' corners are what the strand-VAE cannot represent
    assert errors[True] < 0.8 * errors[False]
    assert main(["eval", "prior", "--smooth"]) == 2
