"""The files of the geometry stage, in ``out/geometry/``:

``lines.ply``
    binary little-endian PLY, one ``vertex`` element with float properties
    ``x y z nx ny nz`` (position in metres and the unit, undirected strand
    tangent), in the frame of the exported groom; trimesh, Blender and
    CloudCompare read it as an oriented point cloud.
``volume.npz``
    the hair volume in the fit frame: ``occupied (nx, ny, nz)`` bool,
    ``origin (3,)`` (centre of voxel 0, metres), ``voxel`` (metres) and
    ``to_export (4, 4)``, the affine map from the fit frame to the export frame.
"""

from __future__ import annotations

import numpy as np

from prior import GroomfitError
from prior.formats.common import atomic_output
from prior.formats.ply import read_elements, write_elements
from recon.geometry.volume import Volume

__all__ = ["export_matrix", "load_volume", "read_lines", "save_volume", "to_frame", "write_lines"]

_COLUMNS = ("x", "y", "z", "nx", "ny", "nz")


def export_matrix(alignment, frame: str) -> np.ndarray:
    """``(4, 4)`` affine fit frame -> export ``frame`` (``capture`` or ``head``)."""
    if frame == "head":
        return np.eye(4)
    if frame != "capture":
        raise GroomfitError(f"frame must be 'capture' or 'head', not {frame!r}")
    return np.asarray(alignment.affine, dtype=np.float64)


def to_frame(points: np.ndarray, tangents: np.ndarray, matrix: np.ndarray):
    """``points (N, 3)`` and unit ``tangents (N, 3)`` mapped by the affine
    ``matrix (4, 4)``; tangents stay unit (float64)."""
    a = np.asarray(matrix, dtype=np.float64)
    p = np.asarray(points, np.float64) @ a[:3, :3].T + a[:3, 3]
    t = np.asarray(tangents, np.float64) @ a[:3, :3].T
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    return p, t


def write_lines(path, points: np.ndarray, tangents: np.ndarray) -> None:
    """Write ``points (N, 3)`` and ``tangents (N, 3)`` (metres, unit) as ``lines.ply``."""
    p, t = np.asarray(points), np.asarray(tangents)
    if p.ndim != 2 or p.shape[1] != 3 or t.shape != p.shape:
        raise GroomfitError(f"lines: points and tangents must be (N, 3), got {p.shape}, {t.shape}")
    cols = np.concatenate([p, t], 1).astype(np.float32)
    write_elements(path, {"vertex": {n: cols[:, i] for i, n in enumerate(_COLUMNS)}},
                   comments=("groomfit lines units=m",))  # fmt: skip


def read_lines(path) -> tuple[np.ndarray, np.ndarray]:
    """``(points (N, 3), tangents (N, 3))`` float32 of a ``lines.ply``."""
    elements, _ = read_elements(path)
    vert = elements.get("vertex")
    if vert is None or any(n not in (vert.dtype.names or ()) for n in _COLUMNS):
        raise GroomfitError(f"{path}: expected a vertex element with x y z nx ny nz")
    cols = np.stack([vert[n].astype(np.float32) for n in _COLUMNS], 1)
    if not np.isfinite(cols).all():
        raise GroomfitError(f"{path}: non-finite points or tangents")
    return cols[:, :3], cols[:, 3:]


def save_volume(path, volume: Volume, to_export: np.ndarray) -> None:
    """Write ``volume`` and the fit -> export affine ``to_export (4, 4)`` (atomic)."""
    with atomic_output(path) as tmp:
        np.savez_compressed(tmp, occupied=volume.occupied, origin=volume.origin,
                            voxel=np.float64(volume.voxel), to_export=to_export)  # fmt: skip


def load_volume(path) -> tuple[Volume, np.ndarray]:
    """The :class:`Volume` of a ``volume.npz`` and its ``to_export (4, 4)``."""
    try:
        with np.load(path) as data:
            vol = Volume(data["occupied"].astype(bool), data["origin"].astype(np.float64),
                         float(data["voxel"]))  # fmt: skip
            matrix = data["to_export"].astype(np.float64)
    except (OSError, KeyError, ValueError) as e:
        raise GroomfitError(f"{path}: not a hair volume ({e})") from None
    if vol.occupied.ndim != 3 or vol.origin.shape != (3,) or matrix.shape != (4, 4):
        raise GroomfitError(f"{path}: bad hair volume shapes")
    return vol, matrix
