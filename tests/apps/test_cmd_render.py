"""``groomfit render``: a capture folder from a groom file, and bad input."""

import json

from prior.formats import write_curves
from prior.synth import generate
from tests.apps.conftest import cli
from tests.conftest import run_cli


def test_render_cli_end_to_end_and_bad_input(tmp_path, capsys):
    src = tmp_path / "g.ply"
    write_curves(src, generate("crew", 1, roots=60).strands.to_curves(), "m")
    r = run_cli("render", str(src), "-o", str(tmp_path / "cap"), "--views", "2", "--size", "32",
                "--supersample", "1", "--json")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["views"] == 2
    assert len(list((tmp_path / "cap" / "images").glob("*.png"))) == 2
    garbage = tmp_path / "head.obj"
    garbage.write_text("this is not a mesh\n")
    for args, message in [
        ((str(tmp_path / "missing.ply"),), "no such file"),
        ((str(src), "--views", "0"), "--views"),
        ((str(src), "--size", "4"), "--size"),
        ((str(src), "--head", str(tmp_path / "nohead.obj")), "no such file"),
        ((str(src), "--head", str(garbage)), "head.obj"),
    ]:
        assert cli("render", *args, "-o", tmp_path / "bad") == 2, args
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
