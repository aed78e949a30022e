"""The benchmark scenes: which grooms, and their rendered, cached captures.

A scene is a held-out procedural groom (a category and a seed of the
``bench`` split, never trained on) or a real groom of
``../shared/data/real-dev`` registered onto the template head, rendered on the
template head or on its own (``own_head``: the groom's head mesh, moved into
the template frame with it, so that the reconstruction's template-head
alignment meets a head that is not the template, as with a person). Rendered scenes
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
    "scene_assets",
    "mesh_scale",
    "scene_key",
    "build_scene",
]

RENDER_VERSION = "render-v1"  # bump when recon.render changes what it draws


@dataclass(frozen=True)
class BenchScene:
    """One benchmark scene: a procedural groom (``category``, ``seed``) or a
    real groom file with the head mesh it was made on (rendered on that mesh
    with ``own_head``, else on the template head)."""

    name: str
    category: str | None = None
    seed: int = 0
    groom_file: str | None = None  # relative to the real-dev folder
    head_file: str | None = None
    roots: str | int = "dense"  # procedural grooms: "dense", "guide" or a count
    own_head: bool = False

    def __post_init__(self) -> None:
        if (self.category is None) == (self.groom_file is None):
            raise GroomfitError(f"scene {self.name}: give a category or a groom file, not both")
        if self.groom_file is not None and self.head_file is None:
            raise GroomfitError(f"scene {self.name}: a real groom needs its head mesh")
        if self.own_head and self.category is not None:
            raise GroomfitError(f"scene {self.name}: own_head is for real grooms")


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
    BenchScene(
        "harolongo_own_head",
        groom_file="digital-salon/harolongo.data",
        head_file="digital-salon/head.obj",
        own_head=True,
    ),  # fmt: skip
    BenchScene(
        "sintel_own_head",
        groom_file="sintel/sintel_hair.tfx",
        head_file="sintel/sintel.obj",
        own_head=True,
    ),  # fmt: skip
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
    alignment = _registration(groom, head_mesh, seed)
    return _to_template(groom, alignment), alignment.matrix


def _registration(groom: Curves, head_mesh, seed: int):
    """The :class:`recon.align.HeadAlignment` (template -> groom frame) of
    :func:`register_real_groom`."""
    import trimesh
    from scipy.spatial import cKDTree

    from recon.align import align_head

    pts, _ = trimesh.sample.sample_surface_even(head_mesh, 6000, seed=seed)
    roots = groom.points[groom.offsets[:-1]].astype(np.float64)
    near, _ = cKDTree(roots).query(pts, distance_upper_bound=0.09)
    pts = np.asarray(pts)[np.isfinite(near)]
    if len(pts) < 50:
        raise GroomfitError("the groom's roots are not on its head mesh (units or frame differ)")
    return align_head(points=pts, up=(0.0, 1.0, 0.0), seed=seed)


def _to_template(groom: Curves, alignment) -> Curves:
    return Curves(
        alignment.to_template(groom.points.astype(np.float64)),
        groom.counts,
        widths=None if groom.widths is None else groom.widths / alignment.scale,
        root_uv=groom.root_uv,
        guide=groom.guide,
    )


def scene_groom(scene: BenchScene) -> Curves:
    """The scene's groom in the template head frame (metres)."""
    return scene_assets(scene)[0]


def scene_assets(scene: BenchScene):
    """``(groom, head)``: the scene's groom in the template head frame (metres)
    and the head mesh it is rendered on in that frame (a ``trimesh.Trimesh``;
    None for the template head). An own head moves with its groom, by the
    same registration."""
    if scene.category is not None:
        from prior.synth import generate

        return generate(scene.category, scene.seed, roots=scene.roots).strands.to_curves(), None
    root = real_dev_dir()
    if root is None:
        raise GroomfitError(f"scene {scene.name}: ../shared/data/real-dev is not present")
    from prior.formats import read_curves
    from prior.formats.mesh import read_mesh

    groom = read_curves(root / scene.groom_file)
    head = read_mesh(root / scene.head_file)
    head.apply_scale(mesh_scale(groom, head))
    alignment = _registration(groom, head, 0)
    if not scene.own_head:
        return _to_template(groom, alignment), None
    head.vertices = alignment.to_template(np.asarray(head.vertices, np.float64))
    return _to_template(groom, alignment), head


def mesh_scale(groom: Curves, head) -> float:
    """Head meshes come in their file's units; grooms are read in metres. Pick
    the power of ten that makes the head as large as the groom's root cloud."""
    roots = groom.points[groom.offsets[:-1]]
    ratio = np.ptp(roots, axis=0).max() / max(np.ptp(head.vertices, axis=0).max(), 1e-12)
    return float(10.0 ** np.round(np.log10(ratio * 1.6)))


def scene_key(scene: BenchScene, cfg) -> str:
    """The cache key of ``scene`` rendered with ``cfg`` (a :class:`recon.render.RenderConfig`)."""
    fields = asdict(scene)
    if not fields["own_head"]:  # keys from before the field existed stay valid
        del fields["own_head"]
    payload = json.dumps([fields, asdict(cfg), RENDER_VERSION], sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def build_scene(scene: BenchScene, root: Path, cfg=None, *, progress: bool = False) -> Path:
    """Render ``scene`` into ``root/<name>`` unless an identical render is there.

    A scene on its own head also writes that mesh, in the capture frame, to
    ``gt/head.ply`` (the template head of ``gt/head_transform.json`` is only
    the registration's estimate of it).

    Returns the capture folder.
    """
    from recon.render import RenderConfig, render_capture

    cfg = cfg or RenderConfig()
    out = Path(root) / scene.name
    key = scene_key(scene, cfg)
    stamp = out / "gt" / "bench_key.txt"
    if stamp.is_file() and stamp.read_text().strip() == key:
        return out
    groom, head = scene_assets(scene)
    render_capture(groom, out, cfg, head_mesh=head, progress=progress)
    if head is not None:  # rendered in the template frame: the capture's
        head.export(out / "gt" / "head.ply")
    stamp.write_text(key + "\n")
    return out
