"""What ``groomfit view`` shows, read from a path: a run folder of ``groomfit
reconstruct``, a capture folder, or a groom file.

:func:`load_view_scene` gathers everything into a :class:`ViewScene` in one
frame, the capture's (metres when the capture is), so the viewer
(:mod:`recon.viewer.server`) only draws:

* a **run**: the dense groom (``groom.data``), the guides (``guides.usd``),
  the head placed by ``head_transform.json``, the capture's cameras and
  photos (from the path in ``metrics.json``), the geometry stage's line field
  and hair volume (``geometry/``) and the capture's ground truth (``gt/``)
  when it has one;
* a **capture**: its cameras, photos and masks, the head when the capture
  has a ``head_transform.json``, and ``gt/groom.*`` when present;
* a **groom file**: its strands (any format groomfit reads).

A run's export frame may be the head's (``--export-frame head``); its files
are then mapped to the capture frame with the run's alignment.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prior import GroomfitError

__all__ = ["CameraView", "ViewScene", "load_view_scene", "placed_head", "volume_surface"]


@dataclass
class CameraView:
    """One calibrated photo of the capture.

    Attributes:
        camera: :class:`recon.camera.Camera` (capture frame; pinhole after
            undistortion, the size of ``image``).
        image: ``(H, W, 3)`` uint8 RGB.
        mask: ``(H, W)`` bool hair mask.
    """

    camera: object
    image: np.ndarray
    mask: np.ndarray


@dataclass
class ViewScene:
    """Everything the viewer draws, in one frame (the capture's).

    Attributes:
        kind: ``"run"``, ``"capture"`` or ``"groom"``.
        title: what the page says it shows.
        groom: ``(N, L, 3)`` float32 dense strands, or None.
        guides: ``(T, L, 3)`` float32 guide strands, or None.
        truth: ``(M, L, 3)`` float32 ground-truth strands, or None.
        head: ``(vertices (V, 3), faces (F, 3))`` of the head, or None.
        views: the cameras with their photos and masks.
        lines: ``(points (P, 3), tangents (P, 3))`` of the line field, or None.
        volume: ``(Q, 3)`` centres of the hair volume's surface voxels, or None.
        stages: name -> ``(T, L, 3)`` guides of the fit's earlier stages (a run
            of the groomgen prior: ``mean hairstyle``, the prior's mean code,
            and ``hairstyle stage``, the fitted code ``h`` decoded; the strand
            stage's are ``guides``).
        voxel: their edge (same units).
        up: ``(3,)`` unit up direction of the head (or +y).
        alignment: the run's or capture's
            :class:`recon.align.HeadAlignment`, or None.
        refine: a run's :class:`recon.viewer.redensify.Redensify` (its fitted
            guides, densified again with other settings), or None.
    """

    kind: str
    title: str
    groom: np.ndarray | None = None
    guides: np.ndarray | None = None
    truth: np.ndarray | None = None
    head: tuple[np.ndarray, np.ndarray] | None = None
    views: list[CameraView] = field(default_factory=list)
    lines: tuple[np.ndarray, np.ndarray] | None = None
    volume: np.ndarray | None = None
    stages: dict[str, np.ndarray] = field(default_factory=dict)
    voxel: float = 0.002
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    alignment: object = None
    refine: object = None

    def head_distance(self, points: np.ndarray) -> np.ndarray | None:
        """``(P,)`` signed distance (template metres) of ``points (P, 3)`` from
        the template head's surface, or None without a head alignment."""
        if self.alignment is None:
            return None
        import torch

        from prior.head import template_head

        local = self.alignment.to_template(np.asarray(points, np.float64))
        with torch.no_grad():
            return template_head().sdf(torch.as_tensor(local, dtype=torch.float32)).numpy()


def _strands(path: Path) -> np.ndarray:
    """``(N, L, 3)`` float32 strands of a groom file, resampled to a common
    count when the file's strands differ in length."""
    from prior.formats import read_curves
    from prior.strands import resample_polylines

    try:
        curves = read_curves(path)
    except GroomfitError:
        raise
    except Exception as e:  # a damaged file of a known format
        raise GroomfitError(f"{path}: cannot read the groom ({type(e).__name__}: {e})") from None
    counts = np.asarray(curves.counts)
    if not len(counts):
        raise GroomfitError(f"{path}: the groom has no strands")
    if (counts < 2).any():
        keep = np.repeat(counts >= 2, counts)
        curves = type(curves)(np.asarray(curves.points)[keep], counts[counts >= 2])
        counts = np.asarray(curves.counts)
    pts = np.asarray(curves.points, np.float32)
    if (counts == counts[0]).all():
        return pts.reshape(len(counts), counts[0], 3)
    flat, _ = resample_polylines(pts, counts, 32)
    return np.asarray(flat, np.float32).reshape(len(counts), 32, 3)


def _truth(capture_dir: Path) -> np.ndarray | None:
    from prior.formats import READ_EXTENSIONS

    gt = sorted(p for p in (capture_dir / "gt").glob("groom.*") if p.suffix in READ_EXTENSIONS)
    return _strands(gt[0]) if gt else None


def placed_head(alignment) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """The template head placed by ``alignment`` (capture frame): ``((vertices
    (V, 3), faces (F, 3)), up (3,))``, ``up`` the head's unit +y."""
    from prior.head import template_head

    mesh = template_head().mesh
    verts = alignment.to_capture(np.asarray(mesh.vertices)).astype(np.float32)
    up = alignment.rotation @ np.array([0.0, 1.0, 0.0])
    return (verts, np.asarray(mesh.faces, np.int32)), up / np.linalg.norm(up)


def volume_surface(volume, to_frame: np.ndarray) -> tuple[np.ndarray, float]:
    """Centres ``(Q, 3)`` float32 of the surface voxels of a hair
    :class:`recon.geometry.volume.Volume`, mapped by the affine ``to_frame
    (4, 4)``, and the voxel edge in that frame."""
    from recon.geometry.volume import surface_voxels

    centres = volume.centres(surface_voxels(volume))
    centres = centres @ to_frame[:3, :3].T + to_frame[:3, 3]
    edge = float(volume.voxel * np.cbrt(abs(np.linalg.det(to_frame[:3, :3]))))
    return np.asarray(centres, np.float32), edge


def _views(capture) -> list[CameraView]:
    return [CameraView(v.camera, v.image, v.mask) for v in capture.views]


def _capture_scene(path: Path, max_image_size: int) -> ViewScene:
    from recon.capture import load_capture

    capture = load_capture(path, max_size=max_image_size)
    align = capture.head_transform
    scene = ViewScene("capture", f"capture {path.name} ({len(capture)} views)",
                      views=_views(capture), truth=_truth(path),
                      alignment=align)  # fmt: skip
    if align is not None:
        scene.head, scene.up = placed_head(align)
    return scene


def _run_scene(path: Path, max_image_size: int) -> ViewScene:
    from recon.align.transform import load_head_alignment
    from recon.capture import load_capture
    from recon.viewer.redensify import Redensify

    try:
        metrics = json.loads((path / "metrics.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise GroomfitError(f"{path}: metrics.json cannot be read ({e})") from None
    align = load_head_alignment(path / "head_transform.json")
    head_frame = metrics.get("export_frame") == "head"

    def to_capture(strands: np.ndarray) -> np.ndarray:
        return align.to_capture(strands).astype(np.float32) if head_frame else strands

    groom = to_capture(_strands(path / "groom.data"))
    scene = ViewScene("run", f"{path.name}: a reconstruction", groom=groom, alignment=align)
    scene.head, scene.up = placed_head(align)
    if (path / "guides.usd").is_file():
        scene.guides = to_capture(_strands(path / "guides.usd"))
    where = metrics.get("capture")
    capture_dir = Path(where) if isinstance(where, str) and where else None
    if capture_dir is None or not capture_dir.is_dir():
        warnings.warn(f"{path}: its capture folder {where!r} is not there; no cameras or photos "
                      "are shown", stacklevel=2)  # fmt: skip
    else:
        capture = load_capture(capture_dir, max_size=max_image_size)
        scene.views = _views(capture)
        scene.truth = _truth(capture_dir)
        scene.title = f"{path.name}: a reconstruction of {capture_dir.name} ({len(capture)} views)"
    _geometry(scene, path / "geometry", align, head_frame)
    if (path / "codes.safetensors").is_file():
        scene.stages = _stage_guides(path / "codes.safetensors", align)
        scene.refine = Redensify.of_run(path, align, metrics.get("export_frame", "capture"))
    return scene


def _stage_guides(path: Path, align) -> dict[str, np.ndarray]:
    """The guides of stage 2's start and result, decoded from a run's codes
    (capture frame); none for a prior other than groomgen."""
    import torch

    from prior.model import GroomPrior, read_codes

    codes, meta = read_codes(path)
    if meta["prior"] != "groomgen" or "h" not in codes:
        return {}
    prior = GroomPrior.load()
    out = {}
    with torch.no_grad():
        for name, h in (("mean hairstyle", prior.hairstyle_vae.code_mean[None]),
                        ("hairstyle stage", codes["h"].float())):  # fmt: skip
            g = prior.decode(h)
            guides = g.strands[0][g.present[0]].numpy()
            out[name] = align.to_capture(guides).astype(np.float32)
    return out


def _geometry(scene: ViewScene, folder: Path, align, head_frame: bool) -> None:
    """The line field and the hair volume's surface of a run, when it has them."""
    from recon.geometry.files import load_volume, read_lines, to_frame

    if (folder / "lines.ply").is_file():
        pts, tan = read_lines(folder / "lines.ply")
        if head_frame:
            pts, tan = to_frame(pts, tan, align.affine)
        scene.lines = (np.asarray(pts, np.float32), np.asarray(tan, np.float32))
    if (folder / "volume.npz").is_file():
        volume, to_export = load_volume(folder / "volume.npz")
        if head_frame:  # export (template) frame -> capture frame
            to_export = align.affine @ to_export
        scene.volume, scene.voxel = volume_surface(volume, to_export)


def load_view_scene(path, max_image_size: int = 512) -> ViewScene:
    """The :class:`ViewScene` of a run folder, a capture folder or a groom file.

    Raises:
        GroomfitError: a path that does not exist, a folder that is neither a
        run nor a capture, or a file groomfit cannot read.
    """
    path = Path(path)
    if not path.exists():
        raise GroomfitError(f"{path}: no such file or folder")
    if path.is_file():
        strands = _strands(path)
        return ViewScene("groom", f"{path.name} ({len(strands)} strands)", groom=strands)
    if (path / "groom.data").is_file() and (path / "head_transform.json").is_file():
        return _run_scene(path, max_image_size)
    if (path / "images").is_dir():
        return _capture_scene(path, max_image_size)
    raise GroomfitError(f"{path}: neither a run folder of groomfit reconstruct (groom.data, "
                        "head_transform.json) nor a capture folder (images/)")  # fmt: skip
