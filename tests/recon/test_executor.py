"""recon.executor: both engines run tasks in fresh processes, report a task's
own failure in one line without retrying it, and retry a worker that died."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from prior import GroomfitError
from recon.executor import Task, ray_available, run_tasks


# the tasks: module-level, so a spawned worker imports them by name
def square(x: int) -> tuple[int, int, int]:
    import torch

    return x * x, os.getpid(), torch.get_num_threads()


def fail(why: str) -> None:
    raise GroomfitError(why)


def die_once(marker: str) -> str:
    """Kill the worker the first time (as the OOM killer would), then succeed."""
    path = Path(marker)
    if not path.exists():
        path.write_text("died")
        os._exit(9)
    return "second time"


def always_die() -> None:
    os._exit(9)


def sleep_long(pid_file: str) -> None:
    Path(pid_file).write_text(str(os.getpid()))
    import time

    time.sleep(120)


def _tasks(tmp_path: Path) -> list[Task]:
    return [
        Task("a", square, (3,)),
        Task("bad", fail, ("the capture has no images/ folder\nsecond line",)),
        Task("crash-once", die_once, (str(tmp_path / "marker"),)),
        Task("b", square, (4,), cpus=2),
        Task("crash", always_die),
    ]


def _check(outcomes, engine: str) -> None:
    by = {o.key: o for o in outcomes}
    assert [o.key for o in outcomes] == ["a", "bad", "crash-once", "b", "crash"]  # tasks' order
    assert by["a"].ok and by["a"].value[0] == 9 and by["a"].value[2] == 1
    assert by["b"].ok and by["b"].value[0] == 16 and by["b"].value[2] == 2  # cpus -> threads
    assert by["a"].value[1] != by["b"].value[1] != os.getpid()  # a fresh process each
    assert by["a"].seconds > 0 and by["a"].peak_rss_mb > 10
    # the task's own error: one line, not retried
    assert not by["bad"].ok and by["bad"].error == "the capture has no images/ folder"
    assert by["bad"].attempts == 1
    # a dead worker is retried once
    assert by["crash-once"].ok and by["crash-once"].value == "second time"
    assert not by["crash"].ok and "worker died" in by["crash"].error
    if engine == "local":
        assert by["crash-once"].attempts == 2 and by["crash"].attempts == 2


def test_local_processes_run_retry_and_report(tmp_path):
    started, ended, ticks = [], [], []
    outcomes = run_tasks(_tasks(tmp_path), engine="local", workers=2, on_start=lambda t: started.append(t.key),
                         on_done=lambda o: ended.append(o.key), on_tick=ticks.append)  # fmt: skip
    _check(outcomes, "local")
    assert sorted(started) == sorted(ended) == sorted(o.key for o in outcomes)
    assert all(1 <= len(t) <= 2 for t in ticks)  # never more than 2 at once


@pytest.mark.skipif(not ray_available(), reason="Ray is not installed: pip install -e '.[cluster]'")
def test_a_local_ray_instance_gives_the_same_outcomes(tmp_path):
    _check(run_tasks(_tasks(tmp_path), engine="ray"), "ray")


def test_bad_arguments_each_give_one_line(tmp_path):
    with pytest.raises(GroomfitError, match="share a name: a"):
        run_tasks([Task("a", square, (1,)), Task("a", square, (2,))])
    with pytest.raises(GroomfitError, match="engine must be one of"):
        run_tasks([Task("a", square, (1,))], engine="spark")
    with pytest.raises(GroomfitError, match="workers must be >= 1"):
        run_tasks([Task("a", square, (1,))], workers=0)
    assert run_tasks([]) == []


@pytest.mark.skipif(not ray_available(), reason="Ray is not installed: pip install -e '.[cluster]'")
def test_an_unreachable_ray_address_is_one_line():
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(GroomfitError, match=f"127.0.0.1:{port} cannot be reached"):
        run_tasks([Task("a", square, (1,))], engine="ray", address=f"127.0.0.1:{port}")


def test_without_ray_the_ray_engine_says_what_to_install(monkeypatch):
    import recon.executor as ex

    monkeypatch.setattr(ex, "ray_available", lambda: False)
    with pytest.raises(GroomfitError, match=r"pip install 'groomfit\[cluster\]'"):
        run_tasks([Task("a", square, (1,))], engine="ray")
    # auto without Ray: local processes
    assert run_tasks([Task("a", square, (5,))], engine="auto")[0].value[0] == 25


def test_an_interrupted_run_leaves_no_worker_behind(tmp_path):
    import time

    pid_file = tmp_path / "pid"

    def interrupt(outcome) -> None:  # as Ctrl-C would, while the sleeper runs
        while not pid_file.exists():
            time.sleep(0.05)
        raise KeyboardInterrupt

    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_tasks([Task("sleeper", sleep_long, (str(pid_file),)), Task("quick", square, (2,))],
                  workers=2, on_done=interrupt)  # fmt: skip
    assert time.monotonic() - t0 < 60
    with pytest.raises(ProcessLookupError):
        os.kill(int(pid_file.read_text()), 0)


@pytest.mark.skipif(not ray_available(), reason="Ray is not installed: pip install -e '.[cluster]'")
def test_a_request_no_ray_node_can_meet_is_one_line():
    with pytest.raises(GroomfitError, match="asks for 64 CPU"):
        run_tasks([Task("big", square, (1,), cpus=64)], engine="ray")
