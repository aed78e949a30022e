"""``groomfit sample`` and ``groomfit interpolate`` with the shipped weights: the
written guides are the prior's, bent out of the head unless told not to; a
densified sample; grooms off the template head are refused."""

import json

import numpy as np
import pytest
import torch

from prior.formats import read_curves
from prior.weights import WEIGHTS_DIR
from tests.apps.conftest import cli

pytestmark = pytest.mark.skipif(
    not (WEIGHTS_DIR / "hairstyle_vae.safetensors").exists(), reason="no shipped weights yet"
)


def test_sample_writes_the_priors_guides_bent_out_of_the_head(tmp_path, capsys):
    from prior.model import GroomPrior

    prior = GroomPrior.load()
    with torch.no_grad():
        raw = prior.decode(prior.sample(seed=3))  # seed 3 grazes the head with many guides
    fixed, report = raw.out_of_head(prior.head)
    on = raw.present[0]
    assert cli("sample", "--seed", 3, "-o", tmp_path / "a.ply", "--json") == 0
    assert json.loads(capsys.readouterr().out)["bent_out_of_head"] == report["bent"] > 20
    assert cli("sample", "--seed", 3, "--no-penetration", "-o", tmp_path / "b.ply") == 0
    for name, guides in (("a.ply", fixed), ("b.ply", raw)):
        c = read_curves(tmp_path / name)
        assert len(c) == int(on.sum()) and (c.counts == 100).all()
        np.testing.assert_allclose(c.points, guides.strands[0][on].reshape(-1, 3), atol=1e-6)


def test_cli_sample_densify_writes_a_full_groom(tmp_path, capsys):
    out = tmp_path / "s3.hair"
    assert cli("sample", "--seed", 3, "--densify", "-o", out, "--json") == 0
    summary = json.loads(capsys.readouterr().out)
    assert 120_000 <= summary["strands"] <= 180_000
    assert summary["seed"] == 3 and "decode" in summary["seconds"]
    assert summary["penetration_permille_after"] == 0.0
    assert len(read_curves(out)) == summary["strands"]


def test_interpolate_rejects_grooms_off_the_template_head(real_dev, tmp_path, capsys):
    groom = real_dev / "sintel" / "sintel_hair.tfx"  # another head, another frame
    assert cli("interpolate", "seed:1", groom, "-o", tmp_path / "i") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not on the template head" in err
    assert cli("interpolate", "seed:x", "seed:2", "-o", tmp_path / "i") == 2


def test_interpolate_refines_a_groom_files_code(tmp_path, capsys):
    out = tmp_path / "s.usda"
    assert cli("sample", "--seed", 1, "--no-penetration", "-o", out) == 0
    for refine in (0, 5):
        assert cli("interpolate", "seed:2", out, "--steps", 2, "--refine", refine,
                   "--no-penetration", "-o", tmp_path / f"r{refine}") == 0  # fmt: skip
    # the far end is the file's groom, as close as its code decodes
    a = read_curves(out).points
    ends = [read_curves(tmp_path / f"r{r}" / "step_01.usda") for r in (0, 5)]
    err = [np.abs(e.points - a).mean() if len(e.points) == len(a) else np.inf for e in ends]
    assert err[1] < err[0], err
    capsys.readouterr()
    assert cli("interpolate", "seed:1", "seed:2", "--refine", -1, "-o", tmp_path / "x") == 2
    assert "--refine must be >= 0" in capsys.readouterr().err
