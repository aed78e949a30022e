"""``groomfit dataset``: a tiny dataset written through the CLI, and a bad count."""

import json

from prior.synth.dataset import load_split, read_manifest
from tests.apps.conftest import cli


def test_cli_dataset(tmp_path, capsys):
    out = tmp_path / "d"
    assert cli("dataset", "-o", out, "--per-category", 1, "--test-per-category", 0,
               "--category", "buzz", "--workers", 1, "--json") == 0  # fmt: skip
    manifest = json.loads(capsys.readouterr().out)
    assert manifest == read_manifest(out)  # what it prints is what it wrote
    assert manifest["categories"] == ["buzz"] and manifest["splits"] == {"train": 1, "test": 0}
    assert list(load_split(out, "train").category) == ["buzz"]
    assert cli("dataset", "-o", tmp_path / "e", "--per-category", 0) == 2


def test_cli_dataset_mixed_counts(tmp_path, capsys):
    out = tmp_path / "m"
    assert cli("dataset", "-o", out, "--per-category", 1, "--test-per-category", 0,
               "--category", "bob", "--category", "mixed", "--mixed", 2, "--mixed-test", 1,
               "--workers", 1, "--json") == 0  # fmt: skip
    manifest = json.loads(capsys.readouterr().out)
    assert manifest["counts"]["mixed"] == {"train": 2, "test": 1}
    assert list(load_split(out, "train").category) == ["bob", "mixed", "mixed"]
    assert cli("dataset", "-o", tmp_path / "n", "--mixed", -1) == 2
    assert cli("dataset", "-o", tmp_path / "o", "--category", "mixed", "--mixed", 0) == 2
