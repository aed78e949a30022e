"""``groomfit densify``: guides to a refined dense groom end to end, the lift
and method flags, bad input."""

import json
import time

import pytest

from prior.formats import read_curves, write_curves
from prior.guide_grid import guide_map
from prior.strands import Strands
from tests.apps.conftest import cli


@pytest.fixture(scope="module")
def guide_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("densify") / "bob.ply"
    assert cli("synth", "--category", "bob", "--seed", 2, "--roots", "guide", "-o", path) == 0
    return path


def test_cli_densify_end_to_end(guide_file, tmp_path, capsys):
    out = tmp_path / "dense.hair"
    argv = ["densify", str(guide_file), "-o", str(out), "--method", "nearest", "--wisps", "20",
            "--stickiness", "0.3", "--noise", "0.05", "--duplicates", "2", "--seed", "4",
            "--units", "cm", "--json"]  # fmt: skip
    start = time.perf_counter()
    assert cli(*argv) == 0
    wall = time.perf_counter() - start
    cap = capsys.readouterr()
    summary = json.loads(cap.out)
    assert summary["guides"] == 320 and 25000 < summary["dense_strands"] < 26500
    assert summary["strands"] <= 2 * summary["dense_strands"]
    assert summary["strands"] > 1.9 * summary["dense_strands"]
    assert summary["penetration_permille_after"] == 0.0
    # one time per stage; together they make up the total, itself within the call's time
    stages = ("upsample", "noise", "wisps", "duplicate", "penetration", "write")
    seconds = summary["seconds"]
    assert set(seconds) == {*stages, "total"}
    assert sum(seconds[s] for s in stages) <= seconds["total"] <= wall
    assert summary["config"]["wisps"] == 20 and summary["method"] == "nearest"
    assert summary["detail_sigma"] == 0.01  # the default: the guides' curls are kept
    for stage in stages:
        assert any(line.startswith(stage) for line in cap.err.splitlines()), stage
    curves = read_curves(out)
    assert len(curves) == summary["strands"] and (curves.counts == 100).all()
    # the file is in centimetres but reads back in metres, roots on the template scalp
    guide_map(Strands.from_curves(curves))
    # deterministic by seed
    out2 = tmp_path / "dense2.hair"
    assert cli(*argv[:3], out2, *argv[4:]) == 0
    assert out.read_bytes() == out2.read_bytes()
    # the text summary (of a quick run: no clearance lift, refinement or copies)
    assert cli("densify", str(guide_file), "-o", str(out2), "--duplicates", "1", "--method",
               "nearest", "--no-lift", "--no-penetration", "--wisps", "0") == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "strands from 320 guides (nearest)" in text and "wrote" in text


def test_cli_densify_bad_input_exits_2(guide_file, tmp_path, capsys):
    off = tmp_path / "off.ply"
    write_curves(off, read_curves(guide_file).transformed(offset=(0.0, 0.3, 0.0)))
    out = str(tmp_path / "x.hair")
    for argv in (
        ["densify", str(off), "-o", out],
        ["densify", str(tmp_path / "missing.ply"), "-o", out],
        ["densify", str(guide_file), "-o", out, "--duplicates", "0"],
        ["densify", str(guide_file), "-o", out, "--noise", "-1"],
        ["densify", str(guide_file), "-o", out, "--wisps", "-3"],
        ["densify", str(guide_file), "-o", out, "--detail-sigma", "-0.01"],
        ["densify", str(guide_file), "-o", str(tmp_path / "x.txt")],
    ):
        assert cli(*argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "error" in err[0], (argv, err)
    assert not (tmp_path / "x.hair").exists()


def test_cli_densify_no_lift(tmp_path, capsys):
    guides = tmp_path / "bun.data"
    assert cli("synth", "--category", "bun", "--seed", "1000001", "--roots", "guide",
               "-o", str(guides)) == 0  # fmt: skip
    quick = ["--method", "nearest", "--duplicates", "1", "--wisps", "0", "--noise", "0",
             "--no-penetration", "--json", "-o", str(tmp_path / "d.ply")]  # fmt: skip
    before = {}
    for flags in ([], ["--no-lift"]):
        capsys.readouterr()
        assert cli("densify", str(guides), *quick, *flags) == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["lift"] == (not flags)
        before[bool(flags)] = summary["penetration_strand_permille_before"]
    assert before[False] == 0.0 and before[True] > 20.0


def test_densify_cli_method_flags(tmp_path, capsys):
    guides = tmp_path / "g.data"
    assert cli("synth", "--category", "buzz", "--seed", "0", "--roots", "guide", "-o",
               str(guides)) == 0  # fmt: skip
    out = tmp_path / "d.ply"
    assert cli("densify", str(guides), "-o", str(out), "--method", "neural", "--no-neural") == 2
    assert not out.exists()
    # the method decides the blend weights, not the clearance lift: without the lift
    # (2/3 of an upsampling) the four runs take seconds
    quick = ["--duplicates", "1", "--wisps", "0", "--noise", "0", "--no-penetration", "--no-lift",
             "--json"]  # fmt: skip
    points = {}
    for flags, method in (([], "neural"), (["--no-neural"], "bilinear"),
                          (["--no-neural", "--method", "nearest"], "nearest"),
                          (["--method", "bilinear"], "bilinear")):  # fmt: skip
        capsys.readouterr()
        assert cli("densify", str(guides), "-o", str(out), *quick, *flags) == 0
        assert json.loads(capsys.readouterr().out)["method"] == method
        points.setdefault(method, []).append(read_curves(out).points)
    assert (points["bilinear"][0] == points["bilinear"][1]).all()
    assert not (points["neural"][0] == points["bilinear"][0]).all()  # neural by default
