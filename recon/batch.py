"""Many captures at once: ``groomfit batch``'s plan, its task and its summary.

Each capture is reconstructed into ``OUT/<capture folder name>/`` by one
task (:func:`reconstruct_capture`, run by :mod:`recon.executor`), with the
checkpoints and resume of ``groomfit reconstruct``: a rerun of the same batch
skips the finished captures (their ``summary.json``) and resumes the
interrupted ones. A task's log goes to ``OUT/batch-logs/<name>.log``. The
summary (:func:`write_summary`) is ``OUT/batch.json`` and ``OUT/batch.md``:
per capture the status, seconds, peak memory, strands, median orientation
error, mean mask IoU and, when the capture has a ground truth (``gt/``),
the F1 at (3 mm, 30 deg).
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prior import GroomfitError
from prior.formats.common import write_bytes_atomic

__all__ = [
    "BATCH_JSON", "BATCH_MD", "LOGS", "SUMMARY", "BatchCapture", "batch_markdown", "current_stage",
    "finished_row", "plan", "reconstruct_capture", "view_summary", "write_summary",
]  # fmt: skip

BATCH_JSON, BATCH_MD = "batch.json", "batch.md"
LOGS = "batch-logs"
SUMMARY = "summary.json"  # in each run folder: the capture's row, written last


@dataclass(frozen=True)
class BatchCapture:
    """One capture of a batch: its ``name`` (the folder's), ``capture`` folder
    and run folder ``out``."""

    name: str
    capture: Path
    out: Path


def plan(captures: list[Path], out: Path) -> list[BatchCapture]:
    """The captures of a batch into ``out``, checked before anything runs.

    Raises:
        GroomfitError: a capture folder that does not exist, two captures with
        the same folder name (they would share a run folder), or a name that
        is the batch's own.
    """
    captures = [Path(c) for c in captures]
    if not captures:
        raise GroomfitError("no capture folders given")
    missing = [str(c) for c in captures if not c.is_dir()]
    if missing:
        raise GroomfitError(f"no such capture folder: {', '.join(missing)}")
    names = [c.resolve().name for c in captures]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise GroomfitError(f"two captures are called {', '.join(twice)}: their runs would share "
                            "OUT/<name>; rename one folder or run them in two batches")  # fmt: skip
    if LOGS in names or any(n in (BATCH_JSON, BATCH_MD) for n in names):
        raise GroomfitError(
            f"a capture folder may not be called {LOGS}, {BATCH_JSON} or {BATCH_MD}"
        )
    out = Path(out)
    for c in captures:
        if out.resolve() == c.resolve() or c.resolve() in out.resolve().parents:
            raise GroomfitError(f"the output folder {out} must not be inside the capture {c}")
    # absolute: a worker (a Ray node) may start in another folder
    return [
        BatchCapture(n, c.resolve(), out.resolve() / n)
        for n, c in zip(names, captures, strict=True)
    ]


def view_summary(metrics: dict) -> dict:
    """``median_orientation_error_deg`` and ``mean_mask_iou`` of a run's
    ``metrics.json`` (``{}`` when it has no per-view numbers)."""
    views = [v for v in metrics.get("views", []) if v.get("orientation_error_deg") is not None]
    if not views:
        return {}
    return {
        "median_orientation_error_deg": round(
            float(np.median([v["orientation_error_deg"] for v in views])), 2
        ),
        "mean_mask_iou": round(float(np.mean([v["mask_iou"] for v in metrics["views"]])), 4),
    }


def _state(run_dir: Path) -> dict | None:
    try:
        return json.loads((run_dir / "checkpoints" / "state.json").read_text())
    except (OSError, ValueError):
        return None


def finished_row(run_dir: Path, config, capture: Path) -> dict | None:
    """The row of a capture an earlier run of this batch finished: its
    ``summary.json`` when the run's last stage is done with these settings
    (``config``, a :class:`recon.config.FitConfig`) on this ``capture``, else
    None (a run with other settings is rerun, and its checkpoint refuses to
    resume, as ``groomfit reconstruct`` does)."""
    state = _state(Path(run_dir))
    if state is None or "export" not in state.get("done", []):
        return None
    if state.get("config") != config.to_dict() or state.get("capture") != str(
        Path(capture).resolve()
    ):
        return None
    try:
        return json.loads((Path(run_dir) / SUMMARY).read_text())
    except (OSError, ValueError):
        return None


def current_stage(run_dir: Path) -> str:
    """What a running capture is doing: the stage of :data:`recon.fit.STAGES`
    after the last one its checkpoint finished (a prior without a hairstyle
    code never finishes that stage), with the step of an optimisation stage
    (``"strands 40"``); ``"starting"`` before its first checkpoint,
    ``"waiting"`` before its run folder exists."""
    from recon.fit import STAGES

    if not Path(run_dir).is_dir():
        return "waiting"
    state = _state(Path(run_dir))
    if state is None:
        return "starting"
    done = [STAGES.index(s) for s in state.get("done", []) if s in STAGES]
    stage = STAGES[min(max(done, default=-1) + 1, len(STAGES) - 1)]
    if state.get("stage") == stage and state.get("step"):
        return f"{stage} {state['step']}"
    return stage


def reconstruct_capture(capture: str, out: str, config, overwrite: bool, log: str,
                        score_points: int = 300_000, since: float = 0.0) -> dict:  # fmt: skip
    """The task of one capture: reconstruct ``capture`` into ``out`` (resuming
    an interrupted run there unless ``overwrite``), score it against the
    capture's ground truth when it has one (:func:`recon.metrics.truth.truth_scores`
    from ``score_points`` points per direction; 0: not scored), write the row
    to ``out/summary.json`` and return it. Progress goes to the file ``log``,
    which the task holds locked (a second batch on the same folder fails).

    ``since`` is when the batch started (``time.time()``): a checkpoint newer
    than that is this batch's own, from an attempt whose worker died, and is
    resumed even with ``overwrite``.

    Raises:
        GroomfitError: whatever stops the reconstruction (a capture that does
        not load, a checkpoint made with other settings, ...), or another
        process working on this capture.
    """
    from recon.executor import peak_rss_mb
    from recon.run_folder import RunFolder

    out, log = Path(out), Path(log)
    log.parent.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("TQDM_MININTERVAL", "10")  # a log file, not a terminal
    t0 = time.perf_counter()
    state = out / "checkpoints" / "state.json"
    if overwrite and state.is_file() and state.stat().st_mtime >= since:
        overwrite = False  # this batch's own checkpoint: a retry resumes it
    with open(log, "a", buffering=1) as f, contextlib.redirect_stderr(f), \
            contextlib.redirect_stdout(f):  # fmt: skip
        _lock(f, capture)
        print(f"groomfit batch: {capture} -> {out} ({time.strftime('%Y-%m-%d %H:%M:%S')})")
        try:
            row = _reconstruct_row(capture, out, config, overwrite, score_points)
        except BaseException:
            traceback.print_exc()  # into the log; the batch shows the one-line reason
            raise
        row["seconds"] = round(time.perf_counter() - t0, 1)
        row["peak_rss_mb"] = round(peak_rss_mb())  # a fresh process per task: its own peak
        print(f"groomfit batch: done in {row['seconds']:.0f} s")
    RunFolder(out).claim(SUMMARY)
    write_bytes_atomic(out / SUMMARY, [(json.dumps(row, indent=1) + "\n").encode()])
    return row


def _lock(f, capture: str) -> None:
    """Hold an exclusive lock on the open log ``f`` until it closes (POSIX;
    elsewhere nothing is locked)."""
    try:
        import fcntl
    except ImportError:
        return
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        raise GroomfitError(f"{capture}: another process is reconstructing it into the same "
                            "folder (a batch still running, or its orphaned worker)") from None  # fmt: skip


def _reconstruct_row(capture: str, out: Path, config, overwrite: bool, score_points: int) -> dict:
    from recon.fit import reconstruct
    from recon.metrics.truth import truth_scores

    resume = not overwrite and (out / "checkpoints" / "state.json").is_file()
    if resume:
        print("resuming the interrupted run")
    result = reconstruct(capture, out, config, resume=resume, overwrite=overwrite, progress=True)
    row = {"status": "done", "strands": result.strands, "guides": result.metrics["guides"],
           **view_summary(result.metrics), "resumed": resume,
           "fit_seconds": result.metrics["seconds"]}  # fmt: skip
    scored = score_points and truth_scores(
        Path(capture), result.paths["groom_data"], config.run.export_frame, max_points=score_points
    )
    if scored:
        row["f1_3mm_30deg"] = scored["scores"]["f1_3mm_30deg"]
        row["chamfer_mm"] = scored["scores"]["chamfer_mm"]
    return row


def write_summary(out: Path, rows: dict[str, dict], meta: dict) -> tuple[Path, Path]:
    """``OUT/batch.json`` (``meta`` and a row per capture) and ``OUT/batch.md``
    (the table), written atomically: rewritten after every capture, so a killed
    batch keeps the rows of the finished ones."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {**meta, "captures": rows}
    paths = out / BATCH_JSON, out / BATCH_MD
    write_bytes_atomic(paths[0], [(json.dumps(doc, indent=1) + "\n").encode()])
    write_bytes_atomic(paths[1], [batch_markdown(rows, meta).encode()])
    return paths


def _how(meta: dict) -> str:
    cpus = f"{meta.get('cpus_per_task', '?')} CPU(s) each"
    if meta.get("engine") == "ray":
        return f"on Ray, as many at once as its CPUs allow, {cpus}"
    return f"{meta.get('workers', '?')} local process(es) at once, {cpus}"


def batch_markdown(rows: dict[str, dict], meta: dict) -> str:
    """The summary table of a batch (``OUT/batch.md``)."""

    def num(row, key, fmt):
        return format(row[key], fmt) if row.get(key) is not None else "-"

    ok = sum(r.get("status") in ("done", "done earlier") for r in rows.values())
    lines = [
        "# groomfit batch",
        "",
        f"{ok} of {len(rows)} captures reconstructed; {_how(meta)}; "
        f"wall time {meta.get('seconds', 0):.0f} s.",
        "",
        "| capture | status | seconds | peak memory (GB) | strands | median orientation "
        "error (deg) | mean mask IoU | F1 (3 mm, 30 deg) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        status = r.get("status", "?")
        if r.get("resumed") and status == "done":
            status = "done (resumed)"
        if r.get("error"):
            status += f": {r['error']}".replace("|", "/")
        peak = r["peak_rss_mb"] / 1024 if r.get("peak_rss_mb") else None
        lines.append(
            f"| {name} | {status} | {num(r, 'seconds', '.0f')} | "
            f"{'-' if peak is None else format(peak, '.2f')} | {num(r, 'strands', 'd')} | "
            f"{num(r, 'median_orientation_error_deg', '.1f')} | {num(r, 'mean_mask_iou', '.3f')} "
            f"| {num(r, 'f1_3mm_30deg', '.3f')} |"
        )
    return "\n".join(lines) + "\n"
