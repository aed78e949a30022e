"""A synthetic capture folder (layout: :mod:`recon.render`): every view of a
groom on a head, the COLMAP model with sparse points, and the truth."""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from prior import GroomfitError
from prior.strands import Curves, Strands
from recon.camera import Camera, orbit_cameras, write_colmap
from recon.render.scene import RenderConfig, make_scene
from recon.render.view import render_view

__all__ = ["random_similarity", "render_capture"]


def random_similarity(seed: int) -> np.ndarray:
    """A random ``(4, 4)`` similarity: rotation up to 20 deg about a random
    axis, scale 0.7-1.3, translation up to 10 cm per axis."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(-20, 20))
    # Rodrigues by hand: kornia's axis_angle_to_rotation_matrix differs in the last bit
    # for half the seeds, which would move every benchmark scene's frame
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    m = np.eye(4)
    m[:3, :3] = rng.uniform(0.7, 1.3) * R
    m[:3, 3] = rng.uniform(-0.1, 0.1, size=3)
    return m


def _similarity_scale(frame: np.ndarray | None) -> tuple[np.ndarray, float]:
    """``frame`` (None: identity) as a checked ``(4, 4)`` similarity, and its scale."""
    m = np.eye(4) if frame is None else np.asarray(frame, dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise GroomfitError("frame must be a finite 4x4 matrix")
    scale = float(np.cbrt(np.linalg.det(m[:3, :3])))
    if scale <= 0 or not np.allclose(m[:3, :3] @ m[:3, :3].T, scale**2 * np.eye(3), atol=1e-6):
        raise GroomfitError("frame must be a similarity (rotation x uniform scale + translation)")
    return m, scale


def _fresh_folders(out: Path) -> None:
    """Empty the render outputs of ``out``; never a capture groomfit did not render."""
    ours = ("images", "masks", "sparse", "gt")
    if any((out / sub).exists() for sub in ours) and not (out / "gt" / "render.json").is_file():
        # never overwrite photos: only an earlier render may be replaced
        raise GroomfitError(f"{out} holds a capture that groomfit render did not write; "
                            "choose another output folder")  # fmt: skip
    for sub in ours:
        if (out / sub).exists():
            shutil.rmtree(out / sub)
    (out / "images").mkdir(parents=True)
    (out / "masks").mkdir()
    (out / "gt" / "orient").mkdir(parents=True)


def _write_view(out: Path, stem: str, view) -> None:
    cv2.imwrite(str(out / "images" / f"{stem}.png"), view.image[..., ::-1])
    cv2.imwrite(str(out / "masks" / f"{stem}.png"), view.mask.astype(np.uint8) * 255)
    np.save(out / "gt" / "orient" / f"{stem}_orient.npy", view.orient)
    np.save(out / "gt" / "orient" / f"{stem}_conf.npy", view.conf)


def _write_truth(out: Path, groom: Curves, copy_of: Path | None, m: np.ndarray, scale: float):
    """``gt/groom.*`` in the capture frame (a copy of the file ``copy_of`` when
    given, else ``groom`` moved by ``m`` into ``gt/groom.ply``) and
    ``gt/head_transform.json``."""
    from prior.formats import write_curves

    if copy_of is not None:
        shutil.copy2(copy_of, out / "gt" / f"groom{''.join(copy_of.suffixes)}")
    else:
        moved = Curves(
            groom.points @ m[:3, :3].T + m[:3, 3],
            groom.counts,
            widths=None if groom.widths is None else groom.widths * scale,
            root_uv=groom.root_uv,
            guide=groom.guide,
        )
        write_curves(out / "gt" / "groom.ply", moved, "m")
    (out / "gt" / "head_transform.json").write_text(
        json.dumps({"matrix": m.tolist()}, indent=2) + "\n"
    )


def render_capture(
    groom: Curves | Path | str,
    out_dir: Path | str,
    config: RenderConfig | None = None,
    *,
    head_mesh=None,
    frame: np.ndarray | None = None,
    sfm_noise: float = 0.001,
    progress: bool = False,
) -> list[Camera]:
    """Render ``groom`` on a head into a capture folder (layout: :mod:`recon.render`).

    Args:
        groom: a :class:`Curves` or a groom file (any groomfit format), head frame.
        out_dir: the capture folder (created; existing render outputs are replaced).
        config: render settings.
        head_mesh: a ``trimesh.Trimesh`` in the groom's frame (default: the template head).
        frame: optional ``(4, 4)`` similarity from the head frame to the capture
            frame (SfM frames are arbitrary); identity by default.
        sfm_noise: std (metres, head frame) of the noise on the sparse points.
        progress: show a progress bar.

    Returns:
        the cameras, in the capture frame.
    """
    from prior.formats import read_curves

    cfg = config or RenderConfig()
    src_path = None
    if not isinstance(groom, Curves):
        src_path = Path(groom)
        groom = read_curves(src_path)
    if len(groom) == 0:
        raise GroomfitError("the groom has no strands")
    strands = Strands.from_curves(groom).points
    if head_mesh is None:
        from prior.head import template_head

        head_mesh = template_head().mesh
    m, scale = _similarity_scale(frame)

    scene = make_scene(strands, head_mesh, cfg)
    cameras = orbit_cameras(
        cfg.views,
        cfg.size,
        target=cfg.target,
        distance=cfg.distance,
        elevations_deg=cfg.elevations_deg,
        fov_deg=cfg.fov_deg,
        seed=cfg.seed,
    )
    out = Path(out_dir)
    _fresh_folders(out)
    rng = np.random.default_rng([cfg.seed, 7])
    sparse = []
    for i, cam in enumerate(tqdm(cameras, desc="render", unit="view", disable=not progress)):
        view = render_view(scene, cam, view_seed=i)
        _write_view(out, cam.stem, view)
        sparse += [view.head_points, view.hair_points]
    pts = np.concatenate(sparse) if sparse else np.zeros((0, 3))
    pts = pts + rng.normal(0, sfm_noise, size=pts.shape)
    pts = pts @ m[:3, :3].T + m[:3, 3]
    cams_out = [c.transformed(m) for c in cameras]
    write_colmap(cams_out, out / "sparse" / "0", points=pts)
    _write_truth(out, groom, src_path if frame is None else None, m, scale)
    settings = asdict(cfg)
    settings["groom"] = None if src_path is None else str(src_path)
    settings["strands"] = len(groom)
    (out / "gt" / "render.json").write_text(json.dumps(settings, indent=2) + "\n")
    return cams_out
