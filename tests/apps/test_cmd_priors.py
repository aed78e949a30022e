"""``groomfit priors`` and ``--prior``: the built-in list, and the example
third-party prior (examples/bezier_prior) registered through the
``groomfit.priors`` entry point, listed, fitted and densified by the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from tests.apps.conftest import FAST, cli
from tests.conftest import REPO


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
    """``python -m apps ARGS...`` in a fresh process that sees the environment ``env``."""
    return subprocess.run([sys.executable, "-m", "apps", *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=REPO, timeout=600)  # fmt: skip


def test_priors_lists_the_registered_names(capsys):
    from prior.registry import prior_names

    assert cli("priors", "--json") == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == prior_names()
    assert all(r["description"].strip() for r in rows)


def test_third_party_prior_through_the_entry_point(capture, tmp_path, capsys):
    env = _register(tmp_path, "bezier", "bezier_prior:load")
    listed = _cli(env, "priors", "--json")
    assert listed.returncode == 0, listed.stderr
    assert "bezier" in [r["name"] for r in json.loads(listed.stdout)]
    out = tmp_path / "out"
    r = _cli(env, "reconstruct", capture, "-o", out, "--prior", "bezier", *FAST, "--json")
    assert r.returncode == 0, r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["prior"] == "bezier" and "hairstyle" not in metrics["history"]
    assert len(metrics["history"]["strands"]) == 4  # 2 steps x the prior's scale 2
    assert json.loads(r.stdout)["strands"] > 1000
    # the codes name their prior, so densify finds it again through the entry point
    # (a quick densification: what matters is that the prior is found)
    d = _cli(env, "densify", out / "codes.safetensors", "-o", tmp_path / "d.data", "--wisps", 0,
             "--duplicates", 1, "--no-penetration", "--no-lift", "--json")  # fmt: skip
    assert d.returncode == 0, d.stderr
    assert json.loads(d.stdout)["guides"] == json.loads(r.stdout)["guides"]
    # without the registration (this process has none) the name is unknown, said in one line
    from prior.registry import prior_names

    if "bezier" in prior_names():
        return  # the example is pip-installed in this environment (README), so it is known
    assert cli("reconstruct", capture, "-o", tmp_path / "x", "--prior", "bezier", *FAST) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown prior 'bezier'" in err[0], err
    assert not (tmp_path / "x").exists()
