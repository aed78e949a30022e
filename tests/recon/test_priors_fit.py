"""Reconstruction with other priors: freq-pca in process, and the example
third-party prior (examples/bezier_prior) registered through the
``groomfit.priors`` entry point and run by the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from prior import GroomfitError
from prior.refine import RefineConfig
from recon.config import preset_config
from recon.fit import reconstruct
from tests.conftest import REPO, tiny_capture

FAST = ["--hairstyle-steps", "4", "--strand-steps", "4", "--candidates", "2",
        "--max-image-size", "96", "--no-report", "--wisps", "0", "--noise", "0",
        "--duplicates", "1", "--no-penetration", "--quiet"]  # fmt: skip


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return tiny_capture(tmp_path_factory.mktemp("capture"), "bob", 5, 1200, render_seed=1)


def _register(tmp_path, name: str, target: str) -> dict:
    """A minimal installed distribution whose entry point registers ``name``;
    returns the environment that sees it (what ``pip install`` would make)."""
    dist = tmp_path / "site" / f"example_{name}-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: example-{name}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[groomfit.priors]\n{name} = {target}\n")
    path = os.pathsep.join([str(tmp_path / "site"), str(REPO / "examples" / "bezier_prior"),
                            str(REPO)])  # fmt: skip
    return {**os.environ, "PYTHONPATH": path}


def _cli(env, *args):
    return subprocess.run([sys.executable, "-m", "apps", *args], capture_output=True, text=True,
                          env=env, cwd=REPO, timeout=600)  # fmt: skip


def test_freq_pca_prior_reconstructs(capture, tmp_path):
    from prior.model import read_codes

    cfg = preset_config(
        "fast", prior="freq-pca", candidates=3, bank=False, hairstyle_steps=4, strand_steps=4,
        max_image_size=96, coverage_pixels=200, interpolate=0, report=False,
        refine=RefineConfig(noise=0.0, wisps=0, duplicates=1, penetration=False),
    )  # fmt: skip
    r = reconstruct(capture, tmp_path / "pca", cfg, progress=False)
    assert r.metrics["prior"] == "freq-pca" and r.strands > 1000
    assert len(r.metrics["history"]["strands"]) == 4
    codes, meta = read_codes(r.paths["codes"])
    assert meta["prior"] == "freq-pca" and codes["h"].shape == (1, 64)
    assert codes["latent_map"].shape == (1, 64, 24, 32)


def test_third_party_prior_through_the_entry_point(capture, tmp_path):
    env = _register(tmp_path, "bezier", "bezier_prior:load")
    listed = _cli(env, "priors", "--json")
    assert listed.returncode == 0, listed.stderr
    assert "bezier" in [r["name"] for r in json.loads(listed.stdout)]
    out = tmp_path / "out"
    r = _cli(env, "reconstruct", str(capture), "-o", str(out), "--prior", "bezier", *FAST, "--json")
    assert r.returncode == 0, r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["prior"] == "bezier" and "hairstyle" not in metrics["history"]
    assert len(metrics["history"]["strands"]) == 8  # 4 steps x the prior's scale 2
    assert json.loads(r.stdout)["strands"] > 1000
    # the codes name their prior, so densify finds it again through the entry point
    d = _cli(env, "densify", str(out / "codes.safetensors"), "-o", str(tmp_path / "d.data"),
             "--wisps", "0", "--duplicates", "1", "--no-penetration")  # fmt: skip
    assert d.returncode == 0, d.stderr
    # without the registration the name is unknown, and said so in one line
    from prior.registry import prior_names

    if "bezier" in prior_names():
        return  # the example is pip-installed in this environment (README), so it is known
    bare = _cli({**os.environ, "PYTHONPATH": str(REPO)}, "reconstruct", str(capture), "-o",
                str(tmp_path / "x"), "--prior", "bezier", *FAST)  # fmt: skip
    assert bare.returncode == 2 and "unknown prior 'bezier'" in bare.stderr


def test_broken_third_party_priors_fail_clearly(tmp_path, monkeypatch):
    from prior.registry import load_prior

    (tmp_path / "mod").mkdir()
    (tmp_path / "mod" / "broken_priors.py").write_text(
        "def raises(**kw):\n    raise RuntimeError('no weights here')\n"
        "def not_a_prior(**kw):\n    return object()\n"
    )
    for name, target in (("raises", "broken_priors:raises"), ("half", "broken_priors:not_a_prior")):
        dist = tmp_path / "site" / f"b_{name}-0.1.dist-info"
        dist.mkdir(parents=True)
        (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: b-{name}\nVersion: 0.1\n")
        (dist / "entry_points.txt").write_text(f"[groomfit.priors]\n{name} = {target}\n")
    monkeypatch.syspath_prepend(str(tmp_path / "mod"))
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    with pytest.raises(GroomfitError, match="broken_priors:raises.*no weights here"):
        load_prior("raises")
    with pytest.raises(GroomfitError, match="prior 'half' is not a groomfit Prior: it lacks name"):
        load_prior("half")
