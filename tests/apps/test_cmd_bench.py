"""``groomfit bench``: the scene and method list, and unknown or clashing names."""

from recon.bench import SCENES, method_names
from tests.apps.conftest import cli


def test_bench_cli_lists_and_rejects_unknown_names(tmp_path, capsys):
    assert cli("bench", "--list") == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == ["scenes: " + " ".join(s.name for s in SCENES),
                     "methods: " + " ".join(method_names())]  # fmt: skip
    assert "harolongo" in lines[0] and "retrieval" in lines[1]
    assert cli("bench", "--methods", "nope", "--scene-dir", tmp_path) == 2
    assert "unknown method" in capsys.readouterr().err
    assert cli("bench", "--scenes", "nope", "--scene-dir", tmp_path) == 2
    assert "unknown scene" in capsys.readouterr().err
    assert cli("bench", "--priors", "nope", "--scene-dir", tmp_path) == 2
    assert "unknown prior(s) nope" in capsys.readouterr().err
    assert cli("bench", "--priors", "all", "--methods", "full") == 2
    assert "exclude" in capsys.readouterr().err
    assert cli("bench", "--methods", "prior:nope", "--scene-dir", tmp_path) == 2
    assert "unknown method" in capsys.readouterr().err
