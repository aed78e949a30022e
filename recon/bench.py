"""The reconstruction benchmark: scenes, methods, and the scoring loop.

Scenes are synthetic captures rendered with :mod:`recon.render` at 16 views of
512² by default: held-out procedural grooms of distinct categories (seeds from
the ``bench`` split, never trained on) and the real grooms of
``../shared/data/real-dev`` registered onto the template head. Rendered
scenes are cached (keyed by their settings) so reruns only pay for the
methods.

A method turns a capture folder into a groom in the capture's frame. Every
method reads the capture through :func:`recon.capture.load_capture`, like a
user's; none sees ``gt/``. Each (scene, method) runs in a fresh process so
``seconds`` and ``peak_rss_mb`` are its own; scoring (:func:`recon.metrics.scores`)
happens afterwards, against ``gt/groom.*``.

Methods are registered in :data:`METHODS`; the reconstruction adds its stages
there under their own names and the full pipeline as ``full``. Every prior of
:mod:`prior.registry` is also a method, ``prior:NAME`` (the full pipeline with
that prior; :func:`prior_method` maps ``groomgen`` to ``full`` and ``none`` to
``points``, which are the same runs), so ``groomfit bench --priors all``
compares priors on the same scenes (:func:`priors_markdown`, :func:`prior_figure`).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from prior import GroomfitError
from prior.strands import Curves

__all__ = [
    "BenchScene",
    "SCENES",
    "METHODS",
    "DEFAULT_METHODS",
    "method_names",
    "prior_method",
    "prior_figure",
    "priors_markdown",
    "register_real_groom",
    "scene_groom",
    "mesh_scale",
    "build_scene",
    "run_method",
    "run_bench",
    "results_markdown",
]

RENDER_VERSION = "render-v1"  # bump when recon.render changes what it draws


@dataclass(frozen=True)
class BenchScene:
    """One benchmark scene: a procedural groom (``category``, ``seed``) or a
    real groom file with the head mesh it was made on."""

    name: str
    category: str | None = None
    seed: int = 0
    groom_file: str | None = None  # relative to the real-dev folder
    head_file: str | None = None
    roots: str | int = "dense"  # procedural grooms: "dense", "guide" or a count


def _bench_seed(i: int) -> int:
    from prior.synth.dataset import BENCH_SEED_BASE

    return BENCH_SEED_BASE + i


SCENES: tuple[BenchScene, ...] = (
    BenchScene("bob", "bob", _bench_seed(0)),
    BenchScene("long_wavy", "long_wavy", _bench_seed(1)),
    BenchScene("side_part", "side_part", _bench_seed(2)),
    BenchScene("ponytail", "ponytail", _bench_seed(3)),
    BenchScene("short_curly", "short_curly", _bench_seed(4)),
    BenchScene("fringe", "fringe", _bench_seed(5)),
    BenchScene(
        "harolongo", groom_file="digital-salon/harolongo.data", head_file="digital-salon/head.obj"
    ),
    BenchScene("sintel", groom_file="sintel/sintel_hair.tfx", head_file="sintel/sintel.obj"),
)


def real_dev_dir() -> Path | None:
    """``../shared/data/real-dev`` next to the checkout, or None."""
    here = Path(__file__).resolve().parents[1]
    path = here.parent / "shared" / "data" / "real-dev"
    return path if path.is_dir() else None


# ----------------------------------------------------------------------------- scenes


def register_real_groom(groom: Curves, head_mesh, seed: int = 0) -> tuple[Curves, np.ndarray]:
    """Bring a groom made on another head onto the template head.

    The template head is aligned (:func:`recon.align.align_head`, robust to
    points off the template) to samples of ``head_mesh`` - the groom's own
    head, in the groom's frame, metres - taken within 9 cm of the groom's
    roots: the cranium, ears and forehead take part, shoulders and bodies
    (which some character meshes include) cannot pull the fit. The inverse
    maps the groom into the template frame.

    Returns:
        the groom in the template frame and the ``(4, 4)`` template -> groom
        frame similarity.
    """
    import trimesh
    from scipy.spatial import cKDTree

    from recon.align import align_head

    pts, _ = trimesh.sample.sample_surface_even(head_mesh, 6000, seed=seed)
    roots = groom.points[groom.offsets[:-1]].astype(np.float64)
    near, _ = cKDTree(roots).query(pts, distance_upper_bound=0.09)
    pts = np.asarray(pts)[np.isfinite(near)]
    if len(pts) < 50:
        raise GroomfitError("the groom's roots are not on its head mesh (units or frame differ)")
    alignment = align_head(points=pts, up=(0.0, 1.0, 0.0), seed=seed)
    moved = Curves(
        alignment.to_template(groom.points.astype(np.float64)),
        groom.counts,
        widths=None if groom.widths is None else groom.widths / alignment.scale,
        root_uv=groom.root_uv,
        guide=groom.guide,
    )
    return moved, alignment.matrix


def scene_groom(scene: BenchScene) -> Curves:
    from prior.formats import read_curves

    if scene.category is not None:
        from prior.synth import generate

        return generate(scene.category, scene.seed, roots=scene.roots).strands.to_curves()
    root = real_dev_dir()
    if root is None:
        raise GroomfitError(f"scene {scene.name}: ../shared/data/real-dev is not present")
    from prior.formats.mesh import read_mesh

    groom = read_curves(root / scene.groom_file)
    head = read_mesh(root / scene.head_file)
    head.apply_scale(mesh_scale(groom, head))
    moved, _ = register_real_groom(groom, head)
    return moved


def mesh_scale(groom: Curves, head) -> float:
    """Head meshes come in their file's units; grooms are read in metres. Pick
    the power of ten that makes the head as large as the groom's root cloud."""
    roots = groom.points[groom.offsets[:-1]]
    ratio = np.ptp(roots, axis=0).max() / max(np.ptp(head.vertices, axis=0).max(), 1e-12)
    return float(10.0 ** np.round(np.log10(ratio * 1.6)))


def _scene_key(scene: BenchScene, cfg) -> str:
    payload = json.dumps([asdict(scene), asdict(cfg), RENDER_VERSION], sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def build_scene(scene: BenchScene, root: Path, cfg=None, *, progress: bool = False) -> Path:
    """Render ``scene`` into ``root/<name>`` unless an identical render is there.

    Returns the capture folder.
    """
    from recon.render import RenderConfig, render_capture

    cfg = cfg or RenderConfig()
    out = Path(root) / scene.name
    key = _scene_key(scene, cfg)
    stamp = out / "gt" / "bench_key.txt"
    if stamp.is_file() and stamp.read_text().strip() == key:
        return out
    groom = scene_groom(scene)
    render_capture(groom, out, cfg, progress=progress)
    stamp.write_text(key + "\n")
    return out


# ----------------------------------------------------------------------------- methods


def _aligned_capture(capture_dir: Path):
    """The capture and the template -> capture transform (the file's, or solved)."""
    from recon.align import align_head
    from recon.capture import load_capture

    capture = load_capture(capture_dir)
    if capture.head_transform is not None:
        return capture, capture.head_transform
    alignment = align_head(
        points=capture.points,
        masks=[v.mask for v in capture.views] if capture.points is None else None,
        cameras=capture.cameras,
    )
    return capture, alignment.matrix


def _to_capture(strands: np.ndarray, matrix: np.ndarray) -> Curves:
    n, length, _ = strands.shape
    pts = strands.reshape(-1, 3).astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
    return Curves(pts, np.full(n, length))


def method_mean(capture_dir: Path, work: Path) -> Curves:
    """The prior's mean hairstyle (the mean code decoded to guides, bilinearly
    upsampled to the dense scalp map), placed by the head alignment. Needs no
    fitting; a floor every method must beat."""
    import torch

    from prior.densify import upsample
    from prior.model import GroomPrior

    _, matrix = _aligned_capture(capture_dir)
    prior = GroomPrior.load()
    with torch.no_grad():
        guides = prior.decode(prior.hairstyle_vae.code_mean[None])
    dense = upsample(guides.strands[0], guides.present[0], method="bilinear")
    return _to_capture(dense.points.numpy(), matrix)


def _silhouette_score(points: np.ndarray, views, radius_px: float = 4.0) -> float:
    """Mean over views of F1 between the hair mask and the strands' footprint
    (projected points dilated by ``radius_px``): how well a groom covers the
    hair and only the hair."""
    import cv2
    import torch

    from recon.distortion import project

    total = 0.0
    pts = torch.from_numpy(points.reshape(-1, 3))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(radius_px) + 1,) * 2)
    for view in views:
        h, w = view.mask.shape
        uv, z = project(pts, view.camera)
        uv = uv.round().long().numpy()
        ok = (z.numpy() > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        foot = np.zeros((h, w), np.uint8)
        foot[uv[ok, 1], uv[ok, 0]] = 1
        foot = cv2.dilate(foot, kernel).astype(bool)
        inter = (foot & view.mask).sum()
        precision = inter / max(foot.sum(), 1)
        recall = inter / max(view.mask.sum(), 1)
        total += 2 * precision * recall / max(precision + recall, 1e-12)
    return total / max(len(views), 1)


def method_retrieval(capture_dir: Path, work: Path, seeds_per_category: int = 2) -> Curves:
    """The best procedural groom from a bank of training-split grooms (every
    category, ``seeds_per_category`` seeds), chosen by silhouette agreement
    with the hair masks in every view, then regenerated at full density."""
    from prior.synth import RECIPES, generate

    capture, matrix = _aligned_capture(capture_dir)
    views = capture.views
    best, best_score = None, -1.0
    for category in RECIPES:
        for seed in range(seeds_per_category):
            guides = generate(category, seed, roots="guide").strands.points.numpy()
            moved = _to_capture(guides, matrix).points.reshape(guides.shape)
            score = _silhouette_score(moved[:, ::4], views)
            if score > best_score:
                best, best_score = (category, seed), score
    dense = generate(best[0], best[1], roots="dense").strands.points.numpy()
    (Path(work) / "retrieved.json").write_text(
        json.dumps({"category": best[0], "seed": best[1], "silhouette_f1": best_score}) + "\n"
    )
    return _to_capture(dense, matrix)


def _method_fit(
    mode: str, capture_dir: Path, work: Path, prior: str = "groomgen", **overrides
) -> Curves:
    """:func:`recon.fit.reconstruct` with the default (``fast``) preset in ``mode``
    with ``prior`` (and ``overrides`` of the config); the groom comes back in the
    capture frame."""
    from prior.formats import read_curves
    from recon.config import preset_config
    from recon.fit import reconstruct

    cfg = preset_config("fast", mode=mode, prior=prior, report=mode == "full", **overrides)
    folder = Path(work) / (mode if prior == "groomgen" else f"{mode}-{prior}")
    result = reconstruct(capture_dir, folder, cfg, overwrite=True, progress=False)
    return read_curves(result.paths["groom_data"])


def method_points(capture_dir: Path, work: Path) -> Curves:
    """Prior-free (the prior ``none``): the guide points themselves optimised
    from straight strands with the reconstruction's image losses (plus
    bending/stretching regularisers), then densified like the full pipeline."""
    return _method_fit("full", capture_dir, work, prior="none")


def method_hairstyle(capture_dir: Path, work: Path) -> Curves:
    """The hairstyle code alone: stages 0-2 of the reconstruction, then densified."""
    return _method_fit("hairstyle", capture_dir, work)


def method_full(capture_dir: Path, work: Path) -> Curves:
    """The full reconstruction (``groomfit reconstruct``, fast preset, with its report)."""
    return _method_fit("full", capture_dir, work)


def method_full_dense(capture_dir: Path, work: Path) -> Curves:
    """The full reconstruction with stage 5, the dense fit, as many steps as the
    quality preset gives it (60: ``groomfit reconstruct --dense-steps 60``)."""
    from recon.config import PRESETS

    return _method_fit("full", capture_dir, work, dense_steps=PRESETS["quality"]["dense_steps"])


METHODS: dict[str, Callable[[Path, Path], Curves]] = {
    "mean": method_mean,
    "retrieval": method_retrieval,
    "points": method_points,
    "hairstyle": method_hairstyle,
    "full": method_full,
    "full-dense": method_full_dense,
}
# what a plain `groomfit bench` runs: the baselines and the default pipeline
# (full-dense, the quality preset's stage 5, adds about 45 s per scene)
DEFAULT_METHODS = ("mean", "retrieval", "points", "hairstyle", "full")


# ----------------------------------------------------------------------------- running


def peak_rss_mb() -> float:
    """This process's peak resident memory in MB.

    Linux: ``VmHWM`` of ``/proc/self/status``, which starts afresh at exec;
    ``ru_maxrss`` would carry the peak of the parent a spawned worker was
    forked from. Elsewhere ``ru_maxrss`` (kB on Linux/BSD, bytes on macOS).
    """
    import resource
    import sys

    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024


def prior_method(prior: str) -> str:
    """The benchmark method that runs the full pipeline with ``prior``."""
    return {"groomgen": "full", "none": "points"}.get(prior, f"prior:{prior}")


def method_names() -> list[str]:
    """Every runnable method: :data:`METHODS`, then ``prior:NAME`` for the other priors."""
    from prior.registry import prior_names

    return list(METHODS) + [
        prior_method(p) for p in prior_names() if prior_method(p) not in METHODS
    ]


def _method(name: str) -> Callable[[Path, Path], Curves]:
    if name in METHODS:
        return METHODS[name]
    if name.startswith("prior:") and name in method_names():
        prior = name.split(":", 1)[1]
        return lambda capture, work: _method_fit("full", capture, work, prior=prior)
    raise GroomfitError(f"unknown method {name!r}; known: {', '.join(method_names())}")


def _work_name(method: str) -> str:
    return method.replace(":", "-")


def _worker(name: str, capture_dir: str, work: str, result: str) -> None:
    from prior.formats import write_curves

    start = time.perf_counter()
    groom = _method(name)(Path(capture_dir), Path(work))
    seconds = time.perf_counter() - start
    write_curves(Path(work) / "pred.ply", groom, "m")
    Path(result).write_text(json.dumps({"seconds": seconds, "peak_rss_mb": peak_rss_mb()}))


def run_method(name: str, capture_dir: Path, work: Path) -> tuple[Curves, dict]:
    """Run method ``name`` on a capture in a fresh process.

    Returns the predicted groom and ``{"seconds", "peak_rss_mb"}``.
    """
    from prior.formats import read_curves

    _method(name)  # unknown names fail here, not in the worker
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    result = work / "result.json"
    result.unlink(missing_ok=True)
    proc = mp.get_context("spawn").Process(
        target=_worker, args=(name, str(capture_dir), str(work), str(result))
    )
    proc.start()
    proc.join()
    if proc.exitcode != 0 or not result.is_file():
        raise RuntimeError(f"method {name} failed on {capture_dir} (exit code {proc.exitcode})")
    return read_curves(work / "pred.ply"), json.loads(result.read_text())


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
) -> dict:
    """Render (or reuse) the scenes, run every method, score.

    ``scene_specs`` replaces the scene set (tests, custom studies). With
    ``reuse``, a (scene, method) whose run folder already holds a finished
    prediction (``pred.ply`` + ``result.json``, e.g. from an interrupted
    bench) is scored again instead of rerun; its seconds and peak RSS are
    those of that run.

    Returns ``{"methods": {NAME: {METRIC: mean}}, "scenes": {SCENE: {NAME:
    {METRIC: value}}}}`` with the metric keys of :func:`recon.metrics.scores`
    plus ``seconds`` and ``peak_rss_mb``. Scenes whose data is missing (the
    real grooms without ``../shared``) are skipped with a message.
    """
    from prior.formats import read_curves
    from recon.metrics import scores

    methods = list(methods or DEFAULT_METHODS)
    for m in methods:
        _method(m)
    chosen = [s for s in scene_specs if scenes is None or s.name in scenes]
    if scenes is not None:
        unknown = set(scenes) - {s.name for s in scene_specs}
        if unknown:
            raise GroomfitError(
                f"unknown scene(s) {', '.join(sorted(unknown))}; known: "
                + ", ".join(s.name for s in scene_specs)
            )
    out: dict = {"methods": {}, "scenes": {}}
    for scene in chosen:
        if scene.category is None and real_dev_dir() is None:
            print(f"bench: skipping {scene.name} (../shared/data/real-dev is not present)")
            continue
        if progress:
            print(f"bench: scene {scene.name}", flush=True)
        capture = build_scene(scene, scene_root, cfg, progress=progress)
        gt = read_curves(next((capture / "gt").glob("groom.*")))
        out["scenes"][scene.name] = {}
        for m in methods:
            work = Path(scene_root) / "runs" / scene.name / _work_name(m)
            if reuse and (work / "result.json").is_file() and (work / "pred.ply").is_file():
                pred, usage = (
                    read_curves(work / "pred.ply"),
                    json.loads((work / "result.json").read_text()),
                )
            else:
                pred, usage = run_method(m, capture, work)
            metrics = scores(pred, gt, max_points=max_points)
            metrics["messiness_rel_mm"] = messiness_mm(pred) - messiness_mm(gt)
            metrics.update({k: round(float(v), 3) for k, v in usage.items()})
            out["scenes"][scene.name][m] = metrics
            if progress:
                print(
                    f"  {m}: f1_3mm_30deg {metrics['f1_3mm_30deg']:.3f}  "
                    f"chamfer {metrics['chamfer_mm']:.1f} mm  {usage['seconds']:.1f} s",
                    flush=True,
                )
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
    from prior.strands import resample_polylines

    counts = np.asarray(groom.counts)
    if (counts == 100).all():
        pts = np.asarray(groom.points).reshape(-1, 100, 3)
    else:
        pts = resample_polylines(np.asarray(groom.points), counts, 100)[0].reshape(-1, 100, 3)
    if len(pts) > max_strands:
        rng = np.random.default_rng(seed)
        pts = pts[np.sort(rng.choice(len(pts), max_strands, replace=False))]
    return messiness(pts) * 1000.0


_COLUMNS = (
    ("f1_2mm_20deg", "F1 2mm/20°", "{:.3f}"),
    ("f1_3mm_30deg", "F1 3mm/30°", "{:.3f}"),
    ("f1_4mm_40deg", "F1 4mm/40°", "{:.3f}"),
    ("chamfer_mm", "Chamfer mm", "{:.2f}"),
    ("seconds", "seconds", "{:.1f}"),
    ("peak_rss_mb", "peak RSS MB", "{:.0f}"),
)


def results_markdown(results: dict, header: str = "") -> str:
    """The benchmark table: per scene and method, then the means."""
    lines = [header.rstrip(), ""] if header else []
    cols = " | ".join(c[1] for c in _COLUMNS)
    lines += [f"| scene | method | {cols} |", "|---|---|" + "---:|" * len(_COLUMNS)]
    for scene, per in results["scenes"].items():
        for m, r in per.items():
            vals = " | ".join(f.format(r[k]) for k, _, f in _COLUMNS)
            lines.append(f"| {scene} | {m} | {vals} |")
    for m, r in results["methods"].items():
        vals = " | ".join(f.format(r[k]) for k, _, f in _COLUMNS)
        lines.append(f"| **mean** | **{m}** | {vals} |")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- comparing priors

_PRIOR_COLUMNS = (
    ("f1_2mm_20deg", "F1 2mm/20°", "{:.3f}"),
    ("f1_3mm_30deg", "F1 3mm/30°", "{:.3f}"),
    ("f1_4mm_40deg", "F1 4mm/40°", "{:.3f}"),
    ("chamfer_mm", "Chamfer mm", "{:.2f}"),
    ("messiness_rel_mm", "messiness vs GT mm", "{:+.3f}"),
    ("seconds", "seconds", "{:.0f}"),
)


def priors_markdown(results: dict, priors: list[str], header: str = "",
                    heldout: dict | None = None, figures: dict | None = None) -> str:  # fmt: skip
    """The prior comparison: mean over scenes per prior, then per scene; with
    ``heldout`` (prior -> :func:`prior.evaluate.hairstyle_metrics`) a table of the
    priors' own encode/decode errors, and ``figures`` (scene -> relative path) links."""
    lines = [header.rstrip(), ""] if header else []
    cols = " | ".join(c[1] for c in _PRIOR_COLUMNS)
    rule = "|---|" + "---:|" * len(_PRIOR_COLUMNS)

    def row(label, r):
        return f"| {label} | " + " | ".join(f.format(r[k]) for k, _, f in _PRIOR_COLUMNS) + " |"

    lines += ["## Mean over scenes", "", f"| prior | {cols} |", rule]
    for p in priors:
        m = results["methods"].get(prior_method(p))
        if m:
            lines.append(row(f"**{p}**", m))
    lines += ["", "## Per scene", "", f"| scene / prior | {cols} |", rule]
    for scene, per in results["scenes"].items():
        for p in priors:
            if prior_method(p) in per:
                lines.append(row(f"{scene} / {p}", per[prior_method(p)]))
    if heldout:
        lines += ["", "## The priors on held-out recipe grooms (encode, decode)", "",
                  "| prior | guide pos. err. mm | guide loc. err. mm | baldness IoU | "
                  "rel. messiness mm | strand level only: rel. messiness mm | grooms |",
                  "|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
        for p, m in heldout.items():
            only = m.get("strand_messiness_rel_mm")
            lines.append(
                f"| {p} | {m['hairstyle_pos_err_mm']:.2f} | {m['hairstyle_loc_err_mm']:.3f} | "
                f"{m['baldness_iou']:.3f} | {m['messiness_rel_mm']:+.3f} | "
                f"{'-' if only is None else f'{only:+.3f}'} | {m['grooms']} |"
            )
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"- {scene}: ![{scene}]({path})" for scene, path in figures.items()]
    return "\n".join(lines) + "\n"


def prior_figure(
    capture_dir: Path, preds: dict, path: Path, view: int = 0, size: int = 320
) -> Path:
    """One view of the capture: the photo, the ground truth and each prior's
    reconstruction (``preds``: label -> :class:`Curves` in the capture frame)
    drawn over it (depth-coloured, the head hides what is behind it); a JPEG row."""
    import cv2

    from prior.formats import read_curves
    from prior.head import template_head
    from recon.align import load_head_alignment
    from recon.capture import load_capture
    from recon.report import draw_strands
    from recon.strand_view import project_strands

    capture = load_capture(capture_dir)
    v = capture.views[min(view, len(capture.views) - 1)]
    head_mesh = None
    transform = Path(capture_dir) / "gt" / "head_transform.json"
    if transform.is_file():
        import trimesh

        head = template_head()
        alignment = load_head_alignment(transform)
        head_mesh = trimesh.Trimesh(alignment.to_capture(np.asarray(head.mesh.vertices)),
                                    head.mesh.faces, process=False)  # fmt: skip
    gt = read_curves(next((Path(capture_dir) / "gt").glob("groom.*")))
    panels = [("photo", v.image)]
    for label, groom in [("ground truth", gt), *preds.items()]:
        pts = np.asarray(groom.points).reshape(-1, 100, 3) if (np.asarray(groom.counts) == 100).all() \
            else None  # fmt: skip
        if pts is None:
            from prior.strands import resample_polylines

            pts = resample_polylines(np.asarray(groom.points), np.asarray(groom.counts), 100)[0]
            pts = pts.reshape(-1, 100, 3)
        proj = project_strands(pts, v.camera, head_mesh)
        dim = (v.image * 0.45).astype(np.uint8)
        panels.append((label, draw_strands(dim, proj, color="depth", max_strands=6000)))
    tiles = []
    for label, img in panels:
        h, w = img.shape[:2]
        f = size / max(h, w)
        tile = cv2.resize(img, (round(w * f), round(h * f)), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)  # fmt: skip
        tiles.append(tile)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(tiles, 1), cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 85])  # fmt: skip
    return path


def prior_predictions(scene_root: Path, scene: str, priors: list[str]) -> dict:
    """label -> the finished prediction of each prior on ``scene`` (those that exist)."""
    from prior.formats import read_curves

    out = {}
    for p in priors:
        f = Path(scene_root) / "runs" / scene / _work_name(prior_method(p)) / "pred.ply"
        if f.is_file():
            out[p] = read_curves(f)
    return out
