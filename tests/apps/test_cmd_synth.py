"""``groomfit synth``: the recipe list, seeded files, roots and parameters, bad input."""

import json

import numpy as np

from prior.formats import read_curves
from prior.synth import CATEGORIES, generate
from tests.apps.conftest import cli
from tests.conftest import run_cli


def test_list_names_first(capsys):
    assert cli("synth", "--list") == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [ln.split("\t")[0] for ln in lines] == list(CATEGORIES)


def test_same_seed_gives_byte_identical_files(tmp_path):
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    for path in (a, b):
        r = run_cli("synth", "--category", "long_curly", "--seed", "7", "-o", str(path))
        assert r.returncode == 0, r.stderr
    assert a.read_bytes() == b.read_bytes()
    c = tmp_path / "c.ply"
    assert cli("synth", "--category", "long_curly", "--seed", 8, "-o", c) == 0
    assert a.read_bytes() != c.read_bytes()


def test_roots_and_params(tmp_path, capsys, head):
    out = tmp_path / "g.usda"
    assert cli("synth", "--category", "bob", "--seed", 1, "--roots", 150, "--param",
               "cut_height=-0.05", "-o", out, "--json") == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out)
    assert summary["strands"] == 150 and summary["params"]["cut_height"] == -0.05
    c = read_curves(out)
    assert len(c) == 150 and (c.counts == 100).all()
    # the file holds the recipe's groom for those settings
    want = generate("bob", 1, roots=150, params={"cut_height": -0.05}, head=head)
    np.testing.assert_allclose(c.points, want.strands.points.reshape(-1, 3).numpy(), atol=1e-6)


def test_bad_input_exits_2(tmp_path, capsys):
    out = tmp_path / "g.ply"
    for argv in (
        ["synth", "--category", "beehive", "-o", out],
        ["synth", "--category", "bob", "-o", out, "--roots", "lots"],
        ["synth", "--category", "bob", "-o", out, "--param", "cut_height"],
        ["synth", "--category", "bob", "-o", out, "--param", "nope=1"],
        ["synth", "--category", "bob"],
    ):
        assert cli(*argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "error" in err


def test_stats_of_one_category(capsys):
    assert cli("synth", "--stats", "--of", "mixed", "--seeds", 1, "--json") == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out["categories"]) == ["mixed"]
    assert out["categories"]["mixed"]["length_median_cm"][0] > 0
    assert cli("synth", "--stats", "--of", "beehive") == 2
    assert "unknown category 'beehive'" in capsys.readouterr().err
