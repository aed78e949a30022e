"""Running the benchmark: every (scene, method) a task in a fresh process, then scored.

Each run is a task of :mod:`recon.executor` (local processes, one at a time
by default, or Ray on one machine or a cluster) so ``seconds`` and
``peak_rss_mb`` are its own; it writes ``pred.ply`` and ``result.json`` into
its run folder (:func:`run_dir`). Scoring (:func:`recon.metrics.scores`, plus
the messiness difference to the ground truth) happens afterwards in the
parent, against ``gt/groom.*``, in the order of the scenes and methods, so the
table is the same however the runs were spread.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from prior import GroomfitError
from prior.strands import Curves
from recon.bench.methods import (
    DEFAULT_METHODS,
    POINT_SET_METHODS,
    resolve_method,
    segment_points,
)
from recon.bench.scenes import SCENES, BenchScene, build_scene, real_dev_dir
from recon.executor import Task, available_cores, peak_rss_mb, run_tasks

__all__ = [
    "peak_rss_mb",
    "run_dir",
    "method_task",
    "run_method",
    "run_bench",
    "messiness_mm",
    "score_run",
    "score_point_set",
    "truth_head",
    "strands_100",
]


def run_dir(scene_root: Path, scene: str, method: str) -> Path:
    """``scene_root/runs/<scene>/<method>`` (``:`` of ``prior:NAME`` as ``-``)."""
    return Path(scene_root) / "runs" / scene / method.replace(":", "-")


def method_task(name: str, capture_dir: str, work: str) -> dict:
    """One (scene, method) run, in its own process (a :class:`recon.executor.Task`):
    the method's groom written to ``work/pred.ply`` and its ``{"seconds",
    "peak_rss_mb"}`` to ``work/result.json`` and returned."""
    from prior.formats import write_curves

    start = time.perf_counter()
    groom = resolve_method(name)(Path(capture_dir), Path(work))
    seconds = time.perf_counter() - start
    write_curves(Path(work) / "pred.ply", groom, "m")
    usage = {"seconds": seconds, "peak_rss_mb": peak_rss_mb()}
    (Path(work) / "result.json").write_text(json.dumps(usage))
    return usage


def run_method(name: str, capture_dir: Path, work: Path) -> tuple[Curves, dict]:
    """Run method ``name`` on a capture in a fresh process.

    Returns the predicted groom and ``{"seconds", "peak_rss_mb"}``.
    """
    from prior.formats import read_curves

    resolve_method(name)  # unknown names fail here, not in the worker
    task = _method_task(name, Path(capture_dir), Path(work), cpus=available_cores())
    outcome = run_tasks([task], workers=1, retries=0)[0]
    if not outcome.ok:
        raise GroomfitError(f"method {name} failed on {capture_dir}: {outcome.error}")
    return read_curves(Path(work) / "pred.ply"), outcome.value


def _method_task(name: str, capture: Path, work: Path, cpus: int, gpus: float = 0.0) -> Task:
    """The task of method ``name`` on ``capture``, keyed ``scene/method``."""
    work.mkdir(parents=True, exist_ok=True)
    (work / "result.json").unlink(missing_ok=True)
    key = f"{work.parent.name}/{work.name}"  # run_dir's scene/method
    return Task(key, method_task, (name, str(capture), str(work)), cpus, gpus)


def _chosen_scenes(scenes: list[str] | None, specs: tuple[BenchScene, ...]) -> list[BenchScene]:
    if scenes is not None:
        unknown = set(scenes) - {s.name for s in specs}
        if unknown:
            raise GroomfitError(
                f"unknown scene(s) {', '.join(sorted(unknown))}; known: "
                + ", ".join(s.name for s in specs)
            )
    return [s for s in specs if scenes is None or s.name in scenes]


def score_run(pred: Curves, gt: Curves, usage: dict, max_points: int | None) -> dict:
    """The metrics of one run: :func:`recon.metrics.scores` against the truth
    resampled to 100 points per strand (as ``groomfit eval recon`` scores by
    default: harolongo stores its strands as 21 vertices 13 mm apart, and a
    point on the curve between two of them is no error at 3 mm), the
    messiness difference to the truth, and the run's usage rounded to 3
    decimals."""
    from recon.metrics import scores

    metrics = scores(pred, strands_100(gt), max_points=max_points)
    metrics["messiness_rel_mm"] = messiness_mm(pred) - messiness_mm(gt)
    metrics.update({k: round(float(v), 3) for k, v in usage.items()})
    return metrics


def score_point_set(pred: Curves, gt: Curves, capture_dir: Path, usage: dict,
                    max_points: int | None) -> dict:  # fmt: skip
    """The metrics of a point-set method's run (:data:`POINT_SET_METHODS`; ``pred``
    from :func:`recon.bench.methods.as_segments`):
    :func:`recon.geometry.score.line_scores` against the truth resampled to
    1 mm -- precision, recall and the covered fraction of the hair surface some
    view sees in front (occluded by the scene's head, :func:`truth_head`) --
    the point count, and the usage."""
    from recon.capture import load_capture
    from recon.geometry.score import dense_truth, line_scores, visible_points
    from recon.metrics import THRESHOLDS, metric_keys

    points, tangents = segment_points(pred)
    truth = dense_truth(gt)
    verts, faces = truth_head(Path(capture_dir))
    cameras = load_capture(capture_dir).cameras
    visible = visible_points(truth.points, cameras, verts, faces)
    if len(points):
        metrics = line_scores(points, tangents, truth, visible, max_points=max_points)
    else:  # nothing found: nothing right, nothing covered
        metrics = {k: 0.0 for k in metric_keys() if not k.startswith("f1")}
        metrics["chamfer_mm"] = float("inf")
        metrics.update({f"covered_{d:g}mm_{a:g}deg": 0.0 for d, a in THRESHOLDS})
        metrics["visible_fraction"] = float(np.mean(visible))
    metrics["points"] = len(points)
    metrics.update({k: round(float(v), 3) for k, v in usage.items()})
    return metrics


def truth_head(capture_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V, 3), faces (F, 3))`` of the head a scene was rendered on, in
    the capture frame: ``gt/head.ply`` (a scene on its own head), else the
    template head where ``gt/head_transform.json`` puts it."""
    if (capture_dir / "gt" / "head.ply").is_file():
        from prior.formats.mesh import read_mesh

        mesh = read_mesh(capture_dir / "gt" / "head.ply")
        return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces)
    from prior.head import template_head
    from recon.align import load_head_alignment

    head = template_head().mesh
    align = load_head_alignment(capture_dir / "gt" / "head_transform.json")
    return align.to_capture(np.asarray(head.vertices)), np.asarray(head.faces)


def run_bench(
    scene_root: Path,
    methods: list[str] | None = None,
    scenes: list[str] | None = None,
    cfg=None,
    *,
    scene_specs: tuple[BenchScene, ...] = SCENES,
    max_points: int | None = None,
    progress: bool = True,
    reuse: bool = False,
    engine: str = "local",
    workers: int = 1,
    address: str | None = None,
    cpus_per_task: int | None = None,
    gpus_per_task: float = 0.0,
) -> dict:
    """Render (or reuse) the scenes, run every method, score.

    ``scene_specs`` replaces the scene set (tests, custom studies). With
    ``reuse``, a (scene, method) whose run folder already holds a finished
    prediction (``pred.ply`` + ``result.json``, e.g. from an interrupted
    bench) is scored again instead of rerun; its seconds and peak RSS are
    those of that run.

    Every run is a task of :func:`recon.executor.run_tasks` (``engine``,
    ``workers``, ``address``; ``cpus_per_task`` torch threads, by default the
    cores over ``workers``): one at a time by default, so seconds compare.
    The results do not depend on how the runs were spread (deterministic fits)
    as long as each run has the same threads (``cpus_per_task``): float sums
    over other thread counts differ in the last digits.

    Returns ``{"methods": {NAME: {METRIC: mean}}, "scenes": {SCENE: {NAME:
    {METRIC: value}}}}`` with the metric keys of :func:`recon.metrics.scores`
    plus ``messiness_rel_mm``, ``seconds`` and ``peak_rss_mb``. Scenes whose
    data is missing (the real grooms without ``../shared``) are skipped with a
    message.

    Raises:
        GroomfitError: an unknown method or scene, or a run that failed (after
        every other run has finished; their predictions stay for ``reuse``).
    """
    from prior.formats import read_curves

    methods = list(methods or DEFAULT_METHODS)
    for m in methods:
        resolve_method(m)
    cpus = cpus_per_task or max(1, available_cores() // max(1, workers))
    captures, tasks = {}, []
    for scene in _chosen_scenes(scenes, scene_specs):
        if scene.category is None and real_dev_dir() is None:
            # on stderr: stdout may be the --json output
            print(f"bench: skipping {scene.name} (../shared/data/real-dev is not present)",
                  file=sys.stderr)  # fmt: skip
            continue
        if progress:
            print(f"bench: scene {scene.name}", flush=True)
        captures[scene.name] = build_scene(scene, scene_root, cfg, progress=progress)
        for m in methods:
            work = run_dir(scene_root, scene.name, m)
            if not (reuse and (work / "result.json").is_file() and (work / "pred.ply").is_file()):
                tasks.append(_method_task(m, captures[scene.name], work, cpus, gpus_per_task))

    def done(o) -> None:
        if progress:
            state = f"{o.seconds:.1f} s" if o.ok else f"failed: {o.error}\n{o.traceback}"
            print(f"  {o.key}: {state.strip()}", flush=True)

    outcomes = run_tasks(tasks, engine=engine, workers=workers, address=address, on_done=done)
    failed = [o for o in outcomes if not o.ok]
    if failed:
        raise GroomfitError("; ".join(f"{o.key} failed ({o.error})" for o in failed))
    out: dict = {"methods": {}, "scenes": {}}
    for name, capture in captures.items():
        gt = read_curves(next((capture / "gt").glob("groom.*")))
        out["scenes"][name] = {}
        for m in methods:
            work = run_dir(scene_root, name, m)
            pred = read_curves(work / "pred.ply")
            usage = json.loads((work / "result.json").read_text())
            if m in POINT_SET_METHODS:
                metrics = score_point_set(pred, gt, capture, usage, max_points)
                line = (f"precision_3mm_30deg {metrics['precision_3mm_30deg']:.3f}  "
                        f"covered {metrics['covered_3mm_30deg']:.3f}")  # fmt: skip
            else:
                metrics = score_run(pred, gt, usage, max_points)
                line = (f"f1_3mm_30deg {metrics['f1_3mm_30deg']:.3f}  "
                        f"chamfer {metrics['chamfer_mm']:.1f} mm")  # fmt: skip
            out["scenes"][name][m] = metrics
            if progress:
                print(f"  {name} {m}: {line}  {usage['seconds']:.1f} s", flush=True)
    for m in methods:
        rows = [s[m] for s in out["scenes"].values() if m in s]
        if rows:
            out["methods"][m] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    return out


def messiness_mm(groom: Curves, max_strands: int = 20000, seed: int = 0) -> float:
    """Paper Eq. 8 messiness (mm) of a groom, on at most ``max_strands`` strands
    (a seeded subset; compare grooms at the same count, since it depends on
    the root spacing), resampled to 100 points."""
    from prior.groom_stats import messiness

    pts = strands_100(groom)
    if len(pts) > max_strands:
        rng = np.random.default_rng(seed)
        pts = pts[np.sort(rng.choice(len(pts), max_strands, replace=False))]
    return messiness(pts) * 1000.0


def strands_100(groom: Curves) -> np.ndarray:
    """``(N, 100, 3)`` strands of ``groom``, resampled by arc length unless
    every strand already has 100 points."""
    counts = np.asarray(groom.counts)
    if (counts == 100).all():
        return np.asarray(groom.points).reshape(-1, 100, 3)
    from prior.strands import resample_polylines

    return resample_polylines(np.asarray(groom.points), counts, 100)[0].reshape(-1, 100, 3)
