"""recon.run_folder: a run lists what it writes and removes nothing else."""

from __future__ import annotations

import pytest

from prior import GroomfitError
from recon.run_folder import MANIFEST, OUTPUTS, RunFolder


def test_an_empty_or_missing_folder_may_hold_a_run(tmp_path):
    RunFolder(tmp_path / "new").check_writable(overwrite=False)
    RunFolder(tmp_path).check_writable(overwrite=False)


def test_a_folder_of_other_files_is_refused_unless_overwrite(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(GroomfitError, match="not empty.*--overwrite"):
        RunFolder(tmp_path).check_writable(overwrite=False)
    RunFolder(tmp_path).check_writable(overwrite=True)


@pytest.mark.parametrize("name", ["checkpoints", "orient", "report"])
def test_someone_elses_folder_named_like_the_runs_own_is_refused_even_with_overwrite(
    tmp_path, name
):
    (tmp_path / name).mkdir()
    (tmp_path / name / "model.pt").write_text("precious")
    with pytest.raises(GroomfitError, match=f"{name} exists and is not a groomfit run"):
        RunFolder(tmp_path).check_writable(overwrite=True)


def test_clear_removes_only_what_was_claimed(tmp_path):
    folder = RunFolder(tmp_path)
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / "groom.usd").write_text("mine too: never claimed")
    folder.clear()
    folder.claim("checkpoints", "groom.data")
    folder.claim("groom.data", "report")  # twice is once
    assert folder.listed() == ["checkpoints", "groom.data", "report"]
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "state.json").write_text("{}")
    (tmp_path / "groom.data").write_text("x")
    (tmp_path / "report").mkdir()
    assert folder.holds_run()
    folder.clear()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["groom.usd", MANIFEST, "notes.txt"]
    assert folder.listed() == [] and folder.holds_run()
    with pytest.raises(ValueError, match="not run outputs"):
        folder.claim("notes.txt")


def test_a_run_from_before_manifests_lists_the_outputs_it_has(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "state.json").write_text("{}")
    (tmp_path / "groom.data").write_text("x")
    (tmp_path / "notes.txt").write_text("mine")
    folder = RunFolder(tmp_path)
    assert folder.holds_run() and folder.listed() == ["checkpoints", "groom.data"]
    assert set(folder.listed()) <= set(OUTPUTS)


@pytest.mark.parametrize("text", ["not json", '{"outputs": ["../../etc"]}', '{"outputs": 3}', "[]"])
def test_a_damaged_manifest_is_one_line_and_removes_nothing(tmp_path, text):
    (tmp_path / MANIFEST).write_text(text)
    (tmp_path / "groom.data").write_text("x")
    with pytest.raises(GroomfitError, match="manifest"):
        RunFolder(tmp_path).clear()
    assert (tmp_path / "groom.data").read_text() == "x"


def test_an_output_folder_that_cannot_be_made_is_one_line(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(GroomfitError, match="cannot make the output folder"):
        RunFolder(tmp_path / "file" / "run").clear()
