"""Run independent tasks at once: local processes, or Ray (one machine or a cluster).

``groomfit batch`` (one task per capture) and ``groomfit bench`` (one task
per scene and method) hand their work to :func:`run_tasks`. A
:class:`Task` names a module-level function (imported by name in the
worker) and its arguments; every task runs in a fresh process, so its
``seconds`` and ``peak_rss_mb`` are its own, with ``cpus`` torch threads.

Two engines, the same scheduling and the same :class:`Outcome`:

* ``local``: at most ``workers`` spawned processes on this machine (no extra
  to install);
* ``ray``: Ray tasks (``pip install 'groomfit[cluster]'``) with ``cpus`` /
  ``gpus`` resource requests, on a local Ray instance sized to the machine
  or, with ``address``, on an existing cluster. Workers must be able to import
  groomfit and see the paths of the tasks (a shared filesystem on a cluster).

A task that raises is a failure with a one-line reason and is not retried
(a bad capture fails the same way twice); a worker that dies (killed, out of
memory) is retried ``retries`` times.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection
import os
import socket
import sys
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from prior import GroomfitError

__all__ = ["ENGINES", "Outcome", "Task", "available_cores", "peak_rss_mb", "ray_available",
           "run_tasks"]  # fmt: skip

ENGINES = ("auto", "local", "ray")
TICK_S = 1.0  # how often ``on_tick`` is called while tasks run


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(*args)`` in a fresh process.

    Attributes:
        key: unique name (a capture's, ``scene/method``).
        fn: a module-level function (pickled by name); its return value must
            pickle.
        args: its arguments.
        cpus: CPU cores it uses (torch threads; Ray's ``num_cpus``).
        gpus: GPUs it needs (Ray's ``num_gpus``; the local engine ignores it).
    """

    key: str
    fn: Callable
    args: tuple = ()
    cpus: int = 1
    gpus: float = 0.0


@dataclass
class Outcome:
    """How a task ended.

    Attributes:
        key: the task's.
        ok: it returned.
        value: what it returned (None on failure).
        error: one line saying why it failed ("" when ok).
        seconds: wall time of its last attempt, in its worker.
        peak_rss_mb: peak resident memory of that worker (MB).
        attempts: 1, or more after worker crashes (Ray: 1 unless every
            attempt's worker died; Ray retries without saying).
        traceback: the traceback of an exception that is not a
            :class:`GroomfitError` (a bug rather than bad input), else "".
    """

    key: str
    ok: bool
    value: object = None
    error: str = ""
    seconds: float = 0.0
    peak_rss_mb: float = 0.0
    attempts: int = 1
    traceback: str = ""


def peak_rss_mb() -> float:
    """This process's peak resident memory in MB.

    Linux: ``VmHWM`` of ``/proc/self/status``, which starts afresh at exec;
    ``ru_maxrss`` would carry the peak of the parent a spawned worker was
    forked from. Elsewhere ``ru_maxrss`` (kB on Linux/BSD, bytes on macOS).
    """
    import resource

    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024


def available_cores() -> int:
    """CPU cores this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def ray_available() -> bool:
    """Whether the ``cluster`` extra (Ray) is installed."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def one_line(e: BaseException) -> str:
    """``e`` as one line: a :class:`GroomfitError`'s message, else ``Type: message``."""
    text = str(e).strip().splitlines()
    text = text[0] if text else ""
    return text if isinstance(e, GroomfitError) else f"{type(e).__name__}: {text}".rstrip(": ")


THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def _call(fn: Callable, args: tuple, cpus: int) -> dict:
    """Run ``fn(*args)`` here (the worker) with ``cpus`` torch threads (the
    local engine also sets :data:`THREAD_VARIABLES` before the worker starts:
    numpy and torch read them when they load, before this runs)."""
    import torch

    torch.set_num_threads(max(1, int(cpus)))
    t0 = time.perf_counter()
    trace = ""
    try:
        value, ok, error = fn(*args), True, ""
    except Exception as e:  # the task's own failure: reported, not retried
        value, ok, error = None, False, one_line(e)
        if not isinstance(e, GroomfitError):  # a bug, not bad input
            trace = traceback.format_exc()
    return {"ok": ok, "value": value, "error": error, "traceback": trace,
            "seconds": time.perf_counter() - t0, "peak_rss_mb": peak_rss_mb()}  # fmt: skip


def _local_worker(conn, fn, args, cpus) -> None:
    """A spawned process of the local engine: send the result, then exit."""
    try:
        conn.send(_call(fn, args, cpus))
    finally:
        conn.close()


def run_tasks(
    tasks: Iterable[Task],
    *,
    engine: str = "local",
    workers: int | None = None,
    address: str | None = None,
    retries: int = 1,
    on_start: Callable[[Task], None] | None = None,
    on_done: Callable[[Outcome], None] | None = None,
    on_tick: Callable[[list[str]], None] | None = None,
) -> list[Outcome]:
    """Run ``tasks`` and return their outcomes in the tasks' order.

    Args:
        engine: ``local``, ``ray`` or ``auto`` (Ray when installed or an
            ``address`` is given, else local).
        workers: tasks at once (local engine; default: the cores over the
            first task's ``cpus``). Ray schedules by the tasks' resources.
        address: an existing Ray cluster (``auto`` or ``HOST:PORT``).
        retries: reruns of a task whose worker died.
        on_start, on_done: called as each task starts (Ray: is submitted) and
            ends, in this process.
        on_tick: called about every second with the keys of the tasks started
            and not ended (Ray: not ended; some may wait for resources).

    Raises:
        GroomfitError: duplicate keys, an unknown engine, Ray asked for but not
        installed, or a Ray address that cannot be reached.
    """
    tasks = list(tasks)
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        twice = sorted({k for k in keys if keys.count(k) > 1})
        raise GroomfitError(f"two tasks share a name: {', '.join(twice)}")
    if engine not in ENGINES:
        raise GroomfitError(f"engine must be one of {', '.join(ENGINES)}, not {engine!r}")
    if engine == "auto":
        engine = "ray" if address or ray_available() else "local"
    if address and engine != "ray":
        raise GroomfitError("a Ray address needs the ray engine")
    if not tasks:
        return []
    hooks = (on_start or (lambda t: None), on_done or (lambda o: None), on_tick or (lambda k: None))
    if engine == "ray":
        done = _run_ray(tasks, address, retries, *hooks)
    else:
        if workers is None:
            workers = max(1, available_cores() // max(1, tasks[0].cpus))
        if workers < 1:
            raise GroomfitError(f"workers must be >= 1, not {workers}")
        done = _run_local(tasks, workers, retries, *hooks)
    return [done[k] for k in keys]


def _start(ctx, task: Task):
    """A spawned worker for ``task`` and the end of the pipe it answers on; the
    thread variables are set in the environment it starts with."""
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_local_worker, args=(send, task.fn, task.args, task.cpus),
                       name=f"groomfit-{task.key}", daemon=False)  # fmt: skip
    saved = {k: os.environ.get(k) for k in (*THREAD_VARIABLES, "OMP_WAIT_POLICY")}
    os.environ.update(dict.fromkeys(THREAD_VARIABLES, str(task.cpus)))
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the CLI (apps/cli.py)
    try:
        proc.start()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    send.close()
    return proc, receive


def _stop(proc, timeout_s: float = 10.0) -> None:
    """End a worker: wait for it, then terminate it, then kill it."""
    proc.join(timeout_s)
    if proc.is_alive():
        proc.terminate()
        proc.join(timeout_s)
    if proc.is_alive():
        proc.kill()
        proc.join()


def _run_local(tasks, workers, retries, on_start, on_done, on_tick) -> dict[str, Outcome]:
    ctx = mp.get_context("spawn")
    waiting = list(tasks)
    attempts = {t.key: 0 for t in tasks}
    running: dict[str, tuple] = {}  # key -> (task, process, connection)
    done: dict[str, Outcome] = {}
    last_tick = time.monotonic()
    try:
        while waiting or running:
            while waiting and len(running) < workers:
                task = waiting.pop(0)
                attempts[task.key] += 1
                running[task.key] = (task, *_start(ctx, task))
                if attempts[task.key] == 1:
                    on_start(task)
            ready = mp.connection.wait([r for _, _, r in running.values()], timeout=TICK_S)
            for key in [k for k, (_, _, r) in running.items() if r in ready]:
                task, proc, receive = running.pop(key)
                try:
                    result = receive.recv()
                except (EOFError, OSError):  # the worker died before it answered
                    result = None
                receive.close()
                _stop(proc, 60.0)
                if result is None and attempts[key] <= retries:
                    waiting.insert(0, task)
                    continue
                if result is None:
                    why = f"the worker died (exit code {proc.exitcode}) after {attempts[key]} attempt(s)"  # fmt: skip
                    outcome = Outcome(key, False, error=why, attempts=attempts[key])
                else:
                    outcome = Outcome(key, attempts=attempts[key], **result)
                done[key] = outcome
                on_done(outcome)
            if time.monotonic() - last_tick >= TICK_S and running:
                on_tick(list(running))
                last_tick = time.monotonic()
    finally:  # Ctrl-C, a signal, an error in a callback: no worker outlives the run
        for _, proc, _receive in running.values():
            proc.terminate()
        for _, proc, receive in running.values():
            _stop(proc, 5.0)
            receive.close()
    return done


def _check_reachable(address: str) -> None:
    """A ``HOST:PORT`` address must accept a connection (``ray.init`` would wait
    for minutes); ``auto`` is checked by Ray itself, at once."""
    if address == "auto" or address.startswith("ray://"):
        return
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=5):
            pass
    except (OSError, ValueError) as e:
        why = getattr(e, "strerror", None) or str(e) or type(e).__name__
        raise GroomfitError(f"Ray cluster at {address} cannot be reached ({why})") from None


def _check_feasible(ray, tasks) -> None:
    """Every task's request must fit one node of the cluster (Ray would wait
    for such a node forever, silently)."""
    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    cpus = max((n.get("CPU", 0.0) for n in nodes), default=0.0)
    gpus = max((n.get("GPU", 0.0) for n in nodes), default=0.0)
    for t in tasks:
        if t.cpus > cpus or t.gpus > gpus:
            raise GroomfitError(
                f"task {t.key} asks for {t.cpus} CPU(s) and {t.gpus:g} GPU(s); the largest node "
                f"of the Ray cluster has {cpus:g} and {gpus:g} (--cpus-per-task, --gpus-per-task)"
            )


def _ray_init(address: str | None):
    if not ray_available():
        raise GroomfitError("the ray engine needs Ray: pip install 'groomfit[cluster]'")
    import ray

    if address:
        _check_reachable(address)
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 logging_level="ERROR", configure_logging=True)  # fmt: skip
    except ConnectionError as e:
        raise GroomfitError(f"Ray cluster at {address} cannot be reached ({one_line(e)})") from None
    return ray


def _run_ray(tasks, address, retries, on_start, on_done, on_tick) -> dict[str, Outcome]:
    ray = _ray_init(address)
    try:
        _check_feasible(ray, tasks)
        remote = ray.remote(max_calls=1)(_call)  # a fresh worker process per task
        refs = {}
        for task in tasks:
            opts = dict(num_cpus=task.cpus, num_gpus=task.gpus, max_retries=retries)
            refs[remote.options(**opts).remote(task.fn, task.args, task.cpus)] = task
            on_start(task)  # submitted; Ray starts it when its resources are free
        done: dict[str, Outcome] = {}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=TICK_S)
            for ref in ready:
                task = refs[ref]
                try:
                    outcome = Outcome(task.key, **ray.get(ref))
                except ray.exceptions.RayTaskError as e:  # e.g. groomfit not importable there
                    outcome = Outcome(task.key, False, traceback=str(e),
                                      error=f"the task could not run on its worker ({one_line(e.cause)})")  # fmt: skip
                except ray.exceptions.RayError as e:  # the worker died, every attempt
                    outcome = Outcome(task.key, False, error=f"the worker died ({one_line(e)})",
                                      attempts=retries + 1)  # fmt: skip
                done[task.key] = outcome
                on_done(outcome)
            if pending:
                on_tick([refs[r].key for r in pending])
        return done
    finally:
        ray.shutdown()
