"""``groomfit orient`` end to end on a rendered capture, against its ground truth."""

import json

import numpy as np
import pytest

from prior.synth import generate
from recon.capture import load_capture
from recon.orientation import CONFIDENT, load_orientation
from recon.render import RenderConfig, render_capture
from tests.apps.conftest import cli


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    root = tmp_path_factory.mktemp("orient") / "cap"
    groom = generate("long_straight", 2_000_000, roots=6000).strands.to_curves()
    render_capture(groom, root, RenderConfig(views=2, size=256))
    return root


def test_orient_writes_maps_that_match_the_rendered_truth(capture, tmp_path, capsys):
    out = tmp_path / "orient"
    assert cli("orient", capture, "-o", out, "--json") == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["views"] == 2
    # straight hair: the Gabor estimate follows the rendered strands closely
    assert summary["gt_median_error_deg"] < 5.0, summary
    # the confident fraction is that of the maps written, over the hair masks
    fractions = []
    with pytest.warns(UserWarning, match="2 view"):  # few views: the fit would be warned
        views = load_capture(capture).views
    for view in views:
        conf = load_orientation(out, view.stem)[1]
        fractions.append((view.mask & (conf >= CONFIDENT)).sum() / view.mask.sum())
    assert summary["confident_fraction"] == pytest.approx(np.mean(fractions), abs=1e-12)
    assert summary["confident_fraction"] > 0.3
    for stem in ("view_000", "view_001"):
        theta, conf = load_orientation(out, stem)
        assert theta.shape == conf.shape == (256, 256)
        inside = np.isfinite(theta)
        assert inside.any() and (conf[~inside] == 0).all()
        assert ((theta[inside] >= 0) & (theta[inside] < np.pi)).all()
        assert (out / f"{stem}_orient.png").is_file()


def test_orient_bad_input_is_one_line(tmp_path, capsys):
    assert cli("orient", tmp_path / "missing", "-o", tmp_path / "o") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "groomfit orient" in err
    (tmp_path / "cap" / "images").mkdir(parents=True)
    assert cli("orient", tmp_path / "cap", "-o", tmp_path / "o") == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert cli("orient", tmp_path / "cap", "-o", tmp_path / "o", "--orientations", 1) == 2
    assert "n_orient" in capsys.readouterr().err
