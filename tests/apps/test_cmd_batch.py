"""``groomfit batch`` end to end on tiny captures: a broken capture is reported
and the others finish; a killed batch skips what it finished and resumes the
rest; bad input is one line; the same on a local Ray instance when Ray is
installed (``pip install -e '.[cluster]'``)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from recon.executor import ray_available
from tests.apps.conftest import FAST, cli

# with the report: its per-view numbers are the table's orientation error and mask IoU
FLAGS = [*(f for f in FAST if f != "--no-report"), "--score-points", 5000, "--quiet"]
SAME = [*FLAGS, "--cpus-per-task", 1]  # as the first batch's tasks: the same floats
NO_RAY = "Ray is not installed: pip install -e '.[cluster]', then python -m pytest tests/apps/test_cmd_batch.py"  # fmt: skip


@pytest.fixture(scope="module")
def captures(capture, tmp_path_factory):
    """Two copies of the tiny capture (``a``, ``c``) and a ``broken`` one (a photo
    and its mask, no cameras)."""
    root = tmp_path_factory.mktemp("batch-captures")
    for name in ("a", "c"):
        shutil.copytree(capture, root / name)
    for part in ("images", "masks"):
        (root / "broken" / part).mkdir(parents=True)
        shutil.copy(sorted((capture / part).iterdir())[0], root / "broken" / part)
    return root


@pytest.fixture(scope="module")
def first_batch(captures, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch") / "out"
    code = cli("batch", captures / "a", captures / "broken", "-o", out, "--engine", "local",
               "--workers", 2, *SAME)  # fmt: skip
    return out, code


def _rows(out):
    return json.loads((out / "batch.json").read_text())["captures"]


def test_a_broken_capture_is_reported_and_the_others_finish(first_batch):
    out, code = first_batch
    assert code == 1  # not every capture succeeded
    doc = json.loads((out / "batch.json").read_text())
    assert doc["engine"] == "local" and doc["workers"] == 2 and doc["cpus_per_task"] == 1
    a, broken = doc["captures"]["a"], doc["captures"]["broken"]
    assert a["status"] == "done" and a["strands"] > 1000 and a["resumed"] is False
    assert a["seconds"] > 0 and a["peak_rss_mb"] > 100 and 0 < a["mean_mask_iou"] <= 1
    assert 0 <= a["f1_3mm_30deg"] <= 1 and a["median_orientation_error_deg"] >= 0
    assert (out / "a" / "groom.usd").is_file() and (out / "a" / "summary.json").is_file()
    assert broken["status"] == "failed" and "\n" not in broken["error"]
    assert "camera" in broken["error"].lower() and (out / "batch-logs" / "broken.log").is_file()
    table = (out / "batch.md").read_text()
    assert "| a | done |" in table and "| broken | failed: " in table


def test_a_killed_batch_skips_what_it_finished_and_resumes_the_rest(first_batch, captures):
    out, _ = first_batch
    argv = [sys.executable, "-m", "apps", "batch", str(captures / "a"), str(captures / "c"),
            "-o", str(out), "--engine", "local", "--workers", 1, *SAME]  # fmt: skip
    proc = subprocess.Popen([str(x) for x in argv], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    state = out / "c" / "checkpoints" / "state.json"
    deadline = time.monotonic() + 300
    try:  # kill the whole batch (driver and worker) once c's hairstyle stage is done
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if "hairstyle" in json.loads(state.read_text())["done"]:
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.1)
        assert proc.poll() is None, "the batch ended before it could be killed"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    rows = _rows(out)
    assert rows["a"]["status"] == "done earlier" and rows["c"]["status"] == "running"
    assert not (out / "c" / "summary.json").exists()

    assert cli("batch", captures / "a", captures / "c", "-o", out, "--engine", "local", *SAME) == 0
    rows = _rows(out)
    assert rows["a"]["status"] == "done earlier" and rows["a"] == {
        **json.loads((out / "a" / "summary.json").read_text()), "status": "done earlier"}  # fmt: skip
    assert rows["c"]["status"] == "done" and rows["c"]["resumed"] is True
    # c is a copy of a: resumed after the kill, with a's one thread, it ends where a's
    # uninterrupted run did
    from prior.formats import read_curves

    ga, gc = (read_curves(out / n / "groom.data").points for n in ("a", "c"))
    assert np.array_equal(ga, gc)
    # other settings: a finished capture is not "done earlier", and its checkpoint
    # refuses to resume with them, as groomfit reconstruct's does
    assert cli("batch", captures / "a", "-o", out, "--engine", "local", *SAME, "--seed", 1) == 1
    assert "other settings" in _rows(out)["a"]["error"]


def test_bad_input_each_give_one_line(captures, tmp_path, capsys, monkeypatch):
    def one_line(*argv) -> str:
        assert cli("batch", *argv, "-o", tmp_path / "out", "--quiet") == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        return err[0]

    assert "no such capture folder" in one_line(captures / "a", tmp_path / "missing")
    (tmp_path / "x" / "a").mkdir(parents=True)
    assert "two captures are called a" in one_line(captures / "a", tmp_path / "x" / "a")
    assert "--workers must be >= 1" in one_line(captures / "a", "--engine", "local", "--workers", 0)
    assert "--score-points" in one_line(captures / "a", "--score-points", -1)
    import recon.executor

    monkeypatch.setattr(recon.executor, "ray_available", lambda: False)
    assert "pip install 'groomfit[cluster]'" in one_line(captures / "a", "--engine", "ray")
    assert not (tmp_path / "out" / "a").exists()  # nothing ran


@pytest.mark.skipif(not ray_available(), reason=NO_RAY)
def test_an_unreachable_ray_address_is_one_line(captures, tmp_path, capsys):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert cli("batch", captures / "a", "-o", tmp_path / "out", "--ray-address",
               f"127.0.0.1:{port}", "--quiet") == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot be reached" in err[0]


@pytest.mark.skipif(not ray_available(), reason=NO_RAY)
def test_a_local_ray_instance_runs_the_batch(captures, tmp_path):
    out = tmp_path / "out"
    code = cli("batch", captures / "a", captures / "c", captures / "broken", "-o", out,
               "--engine", "ray", *FLAGS)  # fmt: skip
    assert code == 1
    rows = _rows(out)
    assert rows["a"]["status"] == rows["c"]["status"] == "done"
    assert rows["broken"]["status"] == "failed" and "camera" in rows["broken"]["error"].lower()
    assert json.loads((out / "batch.json").read_text())["engine"] == "ray"


def test_the_progress_names_the_stage_after_the_last_one_done(tmp_path):
    from recon.batch import current_stage

    run = tmp_path / "run"
    assert current_stage(run) == "waiting"
    (run / "checkpoints").mkdir(parents=True)
    assert current_stage(run) == "starting"
    state = run / "checkpoints" / "state.json"
    state.write_text(json.dumps({"done": ["load", "align", "geometry"], "stage": None}))
    assert current_stage(run) == "hairstyle"
    # a prior without a hairstyle code: that stage is never recorded
    state.write_text(json.dumps({"done": ["load", "align", "geometry", "strands"],
                                 "stage": "strands", "step": 40}))  # fmt: skip
    assert current_stage(run) == "densify"
    state.write_text(json.dumps({"done": ["load", "align", "geometry", "hairstyle"],
                                 "stage": "strands", "step": 40}))  # fmt: skip
    assert current_stage(run) == "strands 40"
