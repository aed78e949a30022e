"""``groomfit batch``: reconstruct many captures at once (local processes or Ray)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from prior import GroomfitError


def add_executor_flags(p, *, default_workers: str) -> None:
    """``--engine --workers --cpus-per-task --gpus-per-task --ray-address``,
    shared with ``groomfit bench``."""
    from recon.executor import ENGINES

    p.add_argument("--engine", choices=ENGINES, default=None,
                   help="where the tasks run: local processes, or Ray (the cluster extra: "
                   "pip install 'groomfit[cluster]'); auto = Ray when installed")  # fmt: skip
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help=f"tasks at once with local processes (default {default_workers})",
    )
    p.add_argument("--cpus-per-task", type=int, metavar="C",
                   help="CPU cores (torch threads) of each task, and Ray's request "
                   "(default: the cores over the tasks at once)")  # fmt: skip
    p.add_argument(
        "--gpus-per-task",
        type=float,
        default=None,
        metavar="G",
        help="GPUs each Ray task requests (default 1 with --device cuda, else 0)",
    )
    p.add_argument("--ray-address", metavar="ADDR",
                   help="run on an existing Ray cluster: auto (this machine's) or HOST:PORT "
                   "(default: a local Ray instance sized to this machine)")  # fmt: skip


def add_parser(sub) -> None:
    from apps.config_flags import add_config_flags
    from recon.metrics.truth import SCORE_POINTS

    p = sub.add_parser(
        "batch",
        help="reconstruct many captures at once",
        description="Reconstruct every CAPTURE into OUT/<capture folder name>/ (as "
        "`groomfit reconstruct`, with any of its flags), several at once: local processes, "
        "or Ray on this machine or a cluster. A rerun of the same batch skips the finished "
        "captures and resumes the interrupted ones. A capture that fails is recorded with its "
        "reason and does not stop the others. Writes OUT/batch.json and OUT/batch.md (per "
        "capture: status, seconds, peak memory, strands, orientation error, mask IoU, F1 "
        "against gt/ when present) and each capture's log to OUT/batch-logs/. Exit code 0 "
        "when every capture succeeded, 1 otherwise.",
    )
    p.add_argument("captures", type=Path, nargs="+", metavar="CAPTURE", help="capture folders")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUT",
                   help="batch folder (one run folder per capture)")  # fmt: skip
    add_config_flags(p)
    add_executor_flags(p, default_workers="the cores over --cpus-per-task")
    p.add_argument("--score-points", type=int, default=SCORE_POINTS, metavar="N",
                   help="score a capture with a ground truth (gt/) from N points per direction, "
                   f"as groomfit demo; 0 = do not score (default {SCORE_POINTS})")  # fmt: skip
    p.add_argument("--overwrite", action="store_true",
                   help="start every capture afresh, even a finished one")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--json", action="store_true", help="print batch.json instead of the table")
    p.set_defaults(run=run)


def checked_engine(args, default: str) -> str:
    """The engine of the executor flags (``default`` when none is named; Ray
    with ``--ray-address``), their values checked."""
    from recon.executor import ray_available

    engine = args.engine or ("ray" if args.ray_address else default)
    if engine == "auto":
        engine = "ray" if ray_available() else "local"
    if args.ray_address and engine != "ray":
        raise GroomfitError("--ray-address needs the ray engine")
    if engine == "ray" and args.workers is not None:
        raise GroomfitError("--workers is for local processes; Ray runs as many tasks as "
                            "--cpus-per-task and --gpus-per-task allow")  # fmt: skip
    for flag, value in (("--workers", args.workers), ("--cpus-per-task", args.cpus_per_task)):
        if value is not None and value < 1:
            raise GroomfitError(f"{flag} must be >= 1, not {value}")
    if args.gpus_per_task is not None and args.gpus_per_task < 0:
        raise GroomfitError(f"--gpus-per-task must be >= 0, not {args.gpus_per_task}")
    return engine


def resources(args, tasks: int, device: str = "cpu") -> tuple[str, int | None, int, float]:
    """``(engine, workers, cpus per task, gpus per task)`` of the flags for
    ``tasks`` tasks on ``device``: by default as many at once as there are
    tasks and cores, the cores shared among them."""
    from recon.executor import available_cores

    engine = checked_engine(args, "auto")
    cores = available_cores()
    at_once = args.workers or max(1, min(tasks, cores))
    if device.startswith("cuda") and engine == "local" and args.workers is None:
        at_once = 1  # local workers would share the one device: one at a time
    cpus = args.cpus_per_task or max(1, cores // at_once)
    workers = (args.workers or max(1, min(at_once, cores // cpus))) if engine == "local" else None
    gpus = args.gpus_per_task
    if gpus is None:
        gpus = 1.0 if device.startswith("cuda") else 0.0
    return engine, workers, cpus, gpus


class Progress:
    """The live display: captures done / running / failed and the stage of each
    running one; one line rewritten on a terminal, a line per change otherwise."""

    def __init__(self, plan, quiet: bool) -> None:
        self.plan = {c.name: c for c in plan}
        self.quiet, self.tty = quiet, sys.stderr.isatty()
        self.done = self.failed = 0
        self.stages: dict[str, str] = {}

    def _print(self, line: str, keep: bool = True) -> None:
        if self.quiet:
            return
        if self.tty:
            end = "\n" if keep else ""
            print(f"\r\x1b[K{line}", end=end, file=sys.stderr, flush=True)
        elif keep:
            print(line, file=sys.stderr, flush=True)

    def say(self, line: str) -> None:
        """A line of its own (nothing when empty)."""
        if line:
            self._print(line)

    def start(self, task) -> None:
        self.stages[task.key] = "waiting"

    def end(self, outcome) -> None:
        self.stages.pop(outcome.key, None)
        if outcome.ok:
            self.done += 1
            self._print(f"batch: {outcome.key} done in {outcome.seconds:.0f} s")
        else:
            self.failed += 1
            self._print(f"batch: {outcome.key} FAILED: {outcome.error}")

    def tick(self, keys: list[str]) -> None:
        from recon.batch import current_stage

        changed = False
        for k in keys:
            stage = current_stage(self.plan[k].out)
            changed |= self.stages.get(k) != stage
            self.stages[k] = stage
        running = ", ".join(f"{k}: {s}" for k, s in self.stages.items())
        line = (f"batch: {self.done} done, {self.failed} failed, {len(self.stages)} running"
                f" ({running})")  # fmt: skip
        if self.tty:
            self._print(line, keep=False)
        elif changed:
            self._print(line)


def _rows(captures, cfg, overwrite: bool) -> tuple[dict[str, dict], list]:
    """The rows of the captures an earlier run of this batch finished with
    these settings (skipped) and the captures to run."""
    from recon.batch import finished_row

    rows, todo = {}, []
    for c in captures:
        row = None if overwrite else finished_row(c.out, cfg, c.capture)
        if row is not None:
            rows[c.name] = {**row, "status": "done earlier"}
        else:
            rows[c.name] = {"status": "waiting"}
            todo.append(c)
    return rows, todo


def _failed_row(outcome, log: Path) -> dict:
    return {"status": "failed", "error": outcome.error, "seconds": round(outcome.seconds, 1),
            "peak_rss_mb": round(outcome.peak_rss_mb) or None, "attempts": outcome.attempts,
            "log": str(log)}  # fmt: skip


def run(args) -> int:
    from apps.cmd_reconstruct import config_from_args
    from apps.output import print_json
    from recon.batch import BATCH_JSON, LOGS, batch_markdown, plan, reconstruct_capture
    from recon.batch import write_summary as write
    from recon.executor import Task, run_tasks

    t0, since = time.perf_counter(), time.time()
    captures = plan(args.captures, args.output)
    cfg = config_from_args(args)
    if args.score_points < 0:
        raise GroomfitError(f"--score-points must be >= 0, not {args.score_points}")
    rows, todo = _rows(captures, cfg, args.overwrite)
    engine, workers, cpus, gpus = resources(args, len(todo), cfg.run.device)
    meta = {"engine": engine, "workers": workers if engine == "local" else "ray",
            "cpus_per_task": cpus, "gpus_per_task": gpus, "seconds": 0.0}  # fmt: skip
    logs = args.output.resolve() / LOGS
    tasks = [Task(c.name, reconstruct_capture, (str(c.capture), str(c.out), cfg, args.overwrite,
                  str(logs / f"{c.name}.log"), args.score_points, since), cpus, gpus)
             for c in todo]  # fmt: skip
    progress = Progress(captures, args.quiet or args.json)
    skipped = [n for n, r in rows.items() if r["status"] == "done earlier"]
    progress.say(f"batch: {len(skipped)} finished earlier, skipped: {', '.join(skipped)}"
                 if skipped else "")  # fmt: skip
    progress.say(f"batch: {len(tasks)} capture(s) to run, {engine} engine, "
                 f"{meta['workers']} at once, {cpus} CPU(s) each; logs in {logs}")  # fmt: skip

    def save() -> None:
        write(args.output, rows, dict(meta, seconds=round(time.perf_counter() - t0, 1)))

    def started(task) -> None:
        progress.start(task)
        rows[task.key] = {"status": "running" if engine == "local" else "submitted"}
        save()

    def ended(outcome) -> None:
        progress.end(outcome)
        if outcome.ok:
            rows[outcome.key] = {**outcome.value, "attempts": outcome.attempts}
        else:
            rows[outcome.key] = _failed_row(outcome, logs / f"{outcome.key}.log")
        save()

    try:
        run_tasks(tasks, engine=engine, workers=workers, address=args.ray_address,
                  on_start=started, on_done=ended, on_tick=progress.tick)  # fmt: skip
    except BaseException:  # Ctrl-C, a signal: the finished rows stay, the others say so
        if any(r["status"] in ("running", "submitted") for r in rows.values()):
            for r in rows.values():
                if r["status"] in ("running", "submitted"):
                    r["status"] = "interrupted"
            save()
        raise
    meta["seconds"] = round(time.perf_counter() - t0, 1)
    write(args.output, rows, meta)
    if args.json:
        print_json({**meta, "captures": rows})
    else:
        print(batch_markdown(rows, meta))
        print(f"wrote {args.output / BATCH_JSON} and batch.md")
    return 1 if any(r["status"] == "failed" for r in rows.values()) else 0
