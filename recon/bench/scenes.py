"""The benchmark scenes: which grooms, and their rendered, cached captures.

A scene is a held-out procedural groom (a category and a seed of the
``bench`` split, never trained on) or a real groom of
``../shared/data/real-dev`` registered onto the template head. Rendered scenes
are cached under their folder, keyed by the scene, the render settings and
:data:`RENDER_VERSION`, so reruns only pay for the methods.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from prior import GroomfitError
from prior.strands import Curves

__all__ = [
    "RENDER_VERSION",
    "BenchScene",
    "SCENES",
    "real_dev_dir",
    "register_real_groom",
    "scene_groom",
    "mesh_scale",
    "scene_key",
    "build_scene",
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
    checkout = Path(__file__).resolve().parents[2]
    path = checkout.parent / "shared" / "data" / "real-dev"
    return path if path.is_dir() else None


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
    """The scene's groom in the template head frame (metres)."""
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


def scene_key(scene: BenchScene, cfg) -> str:
    """The cache key of ``scene`` rendered with ``cfg`` (a :class:`recon.render.RenderConfig`)."""
    payload = json.dumps([asdict(scene), asdict(cfg), RENDER_VERSION], sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def build_scene(scene: BenchScene, root: Path, cfg=None, *, progress: bool = False) -> Path:
    """Render ``scene`` into ``root/<name>`` unless an identical render is there.

    Returns the capture folder.
    """
    from recon.render import RenderConfig, render_capture

    cfg = cfg or RenderConfig()
    out = Path(root) / scene.name
    key = scene_key(scene, cfg)
    stamp = out / "gt" / "bench_key.txt"
    if stamp.is_file() and stamp.read_text().strip() == key:
        return out
    groom = scene_groom(scene)
    render_capture(groom, out, cfg, progress=progress)
    stamp.write_text(key + "\n")
    return out
