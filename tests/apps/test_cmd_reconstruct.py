"""groomfit reconstruct end to end on a tiny rendered capture: outputs, the
run-folder rules (--resume / --overwrite), stage 5's flag, missing masks,
and the fitted codes feeding densify and sample."""

from __future__ import annotations

import contextlib
import io
import json
import shutil

import pytest
import torch

from recon.fit import STAGES
from tests.apps.conftest import FAST, cli

DENSE = ["--dense-steps", 2]
"""The shared run's stage-5 flag (two steps of the dense fit)."""


@pytest.fixture(scope="module")
def fitted(capture, tmp_path_factory):
    """``(folder, JSON summary)`` of one finished ``reconstruct --json`` of the
    capture with FAST and DENSE flags (DENSE last: it turns stage 5 back on),
    shared by the tests of its outputs (a fit is most of each test's time);
    read only: a test that changes a run copies it first."""
    from tests.conftest import _listing

    out = tmp_path_factory.mktemp("fitted") / "run"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert cli("reconstruct", capture, "-o", out, "--json", *FAST, *DENSE) == 0
    before = _listing(out)
    yield out, json.loads(stdout.getvalue())
    assert _listing(out) == before, "a test wrote into the shared run"


def test_cli_reconstruct_end_to_end_and_bad_input(capture, fitted, tmp_path, capsys):
    from prior.formats import read_curves

    run, summary = fitted
    assert summary["strands"] > 1000 and set(summary["stage_seconds"]) == set(STAGES)
    assert len(read_curves(run / "groom.usd")) == summary["strands"]
    out = tmp_path / "cli"
    shutil.copytree(run, out)
    # a second run into the same folder needs --resume or --overwrite
    assert cli("reconstruct", capture, "-o", out, "--json", *FAST, *DENSE) == 2
    assert "--resume" in capsys.readouterr().err
    assert cli("reconstruct", capture, "-o", out, "--json", "--resume", *FAST, *DENSE) == 0
    capsys.readouterr()
    assert cli("reconstruct", tmp_path / "nope", "-o", out) == 2
    assert cli("reconstruct", capture, "-o", out, "--resume", "--overwrite") == 2
    assert "exclude" in capsys.readouterr().err
    # flags reach the config the checkpoint records
    state = json.loads((out / "checkpoints" / "state.json").read_text())
    assert state["config"]["steps"]["hairstyle_steps"] == 2
    assert (
        state["config"]["densify"]["refine"]["wisps"] == 0 and not state["config"]["run"]["report"]
    )
    # a damaged checkpoint is one line under --resume, whatever is wrong with it
    from safetensors.torch import save_file

    ckpt = out / "checkpoints" / "strands.safetensors"
    good = ckpt.read_bytes()
    for damage in ("bytes", "shape"):
        if damage == "bytes":
            ckpt.write_bytes(good[: len(good) // 2])
        else:
            save_file({"param": torch.zeros(3, 2), "step": torch.tensor([2]),
                       "lr": torch.tensor([0.1])}, str(ckpt))  # fmt: skip
        assert cli("reconstruct", capture, "-o", out, "--resume", "--quiet", *FAST,
                   *DENSE) == 2, damage  # fmt: skip
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "strands.safetensors: damaged checkpoint" in err[0], damage
        assert "--overwrite" in err[0]


def test_fitted_codes_feed_densify_and_sample(fitted, tmp_path, capsys):
    from prior.formats import read_curves

    out, summary = fitted
    codes = out / "codes.safetensors"
    assert cli("sample", "--codes", codes, "-o", tmp_path / "guides.usda") == 0
    guides = read_curves(tmp_path / "guides.usda")
    assert len(guides) == summary["guides"] == len(read_curves(out / "guides.usd"))
    assert cli("densify", codes, "-o", tmp_path / "dense.data", "--duplicates", 1, "--wisps", 0,
                "--no-penetration", "--json") == 0  # fmt: skip
    assert len(read_curves(tmp_path / "dense.data")) > 1000
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a safetensors file")
    assert cli("densify", bad, "-o", tmp_path / "x.data") == 2


def test_cli_dense_steps(capture, fitted, tmp_path, capsys):
    out, s = fitted
    m = json.loads((out / "metrics.json").read_text())
    # the stage times are the run's, parts of the command's total
    assert s["stage_seconds"] == {k: v["seconds"] for k, v in m["stages"].items()}
    assert sum(s["stage_seconds"].values()) <= s["seconds"] + 1e-3  # seconds: 3 decimals
    assert m["dense_fit"]["steps"] == 2 and len(m["history"]["dense_fit"]) == 2
    assert cli("reconstruct", capture, "-o", tmp_path / "bad", *FAST, "--dense-steps", -1) == 2
    assert "dense-steps" in capsys.readouterr().err


def test_cli_reconstruct_without_masks_needs_auto_masks(capture, tmp_path, capsys):
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(capture, bare, ignore=shutil.ignore_patterns("masks"))
    flags = [*FAST, "--method", "nearest"]
    assert cli("reconstruct", bare, "-o", tmp_path / "a", *flags) == 2
    capsys.readouterr()
    assert cli("reconstruct", bare, "-o", tmp_path / "b", "--auto-masks", "--json", *flags) == 0
    assert json.loads(capsys.readouterr().out)["strands"] > 100
    state = json.loads((tmp_path / "b" / "checkpoints" / "state.json").read_text())
    assert state["config"]["run"]["auto_masks"]
    assert state["config"]["densify"]["upsample"] == "nearest"


def test_cli_reconstruct_never_removes_what_it_did_not_write(capture, tmp_path, capsys):
    from recon.run_folder import OUTPUTS, RunFolder

    p = tmp_path / "P"  # someone's project: its checkpoints are not ours
    (p / "checkpoints").mkdir(parents=True)
    (p / "checkpoints" / "model.pt").write_text("precious")
    assert cli("reconstruct", capture, "-o", p, *FAST) == 2
    assert "not empty and holds no groomfit run" in capsys.readouterr().err
    assert cli("reconstruct", capture, "-o", p, "--overwrite", *FAST) == 2
    assert "checkpoints exists and is not a groomfit run" in capsys.readouterr().err
    assert (p / "checkpoints" / "model.pt").read_text() == "precious"
    q = tmp_path / "Q"  # a folder with files of the user's: written into only when asked
    q.mkdir()
    (q / "notes.txt").write_text("mine")
    (q / "report.html").write_text("my report")  # named like an output this run does not write
    assert cli("reconstruct", capture, "-o", q, "--overwrite", "--quiet", *FAST) == 0
    capsys.readouterr()
    written = {n for n in OUTPUTS if (q / n).exists()} - {"report.html"}
    listed = set(RunFolder(q).listed())
    assert written <= listed and not listed & {"report.html", "report", "demo.json"}
    RunFolder(q).clear()  # what the next fresh start does first
    assert sorted(p.name for p in q.iterdir()) == ["groomfit-run.json", "notes.txt", "report.html"]
    assert (q / "report.html").read_text() == "my report"


def test_cli_reconstruct_warns_of_a_full_mask_and_few_views(tmp_path, capsys):
    import cv2

    from tests.conftest import tiny_capture

    few = tiny_capture(tmp_path / "few", "bob", 3, 1500, views=3)
    mask = sorted((few / "masks").glob("*.png"))[0]
    cv2.imwrite(str(mask), cv2.imread(str(mask), cv2.IMREAD_GRAYSCALE) * 0 + 255)
    out = tmp_path / "out"
    assert cli("reconstruct", few, "-o", out, "--quiet", *FAST) == 0
    err = capsys.readouterr().err.splitlines()  # one line each, as the errors
    assert (f"groomfit reconstruct: warning: view '{mask.stem}': the hair mask covers 100% of "
            "the photo; is it a hair mask?") in err  # fmt: skip
    assert any(w.startswith("groomfit reconstruct: warning: capture ") and "3 view(s)" in w
               for w in err)  # fmt: skip
    warned = json.loads((out / "metrics.json").read_text())["warnings"]
    assert any("covers 100%" in w for w in warned) and any("3 view(s)" in w for w in warned)
