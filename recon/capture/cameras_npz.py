"""IDR / NeuS / Neural Haircut ``cameras.npz`` camera source.

``world_mat_i`` (3x4 or 4x4) is ``K [R | t]`` up to scale and sign; it is
decomposed with ``cv2.decomposeProjectionMatrix`` (sign fixed so the rotation
is proper and K has a positive diagonal, K normalised to ``K[2, 2] = 1``).
Index ``i`` pairs with the i-th photo of ``images/`` in sorted order. These
tools cast rays through integer pixel coordinates ``0 .. W-1``, which is
groomfit's convention, so K is used as is. Cameras are returned in the
ORIGINAL world that ``world_mat`` projects; the optional ``scale_mat_i``
(normalised unit sphere -> that world, the same for every i) is kept as
``Capture.normalization``.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from prior import GroomfitError
from recon.camera import Camera
from recon.capture.common import CameraEntry, check_finite, one_line, view_error

__all__ = ["npz_entries"]


def _decompose_projection(stem: str, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``K (3, 3)`` (K[2, 2] = 1, positive diagonal), proper ``R``, ``t`` of ``P ~ K [R | t]``."""
    if np.linalg.cond(P[:, :3]) > 1e12:
        raise view_error(stem, "cameras.npz: world_mat is singular (not K [R | t])")
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    K, R, c = cv2.decomposeProjectionMatrix(P)[:3]
    signs = np.diag(np.sign(np.diag(K)))
    K = K @ signs
    R = signs @ R
    K = K / K[2, 2]
    center = c[:3, 0] / c[3, 0]
    return K, R, -R @ center


def npz_entries(path: Path, images: dict[str, Path]):
    """Photos of the ``world_mat_<i>`` of the ``cameras.npz`` at ``path``.

    Args:
        path: the ``.npz`` file.
        images: the capture's photos by stem (paired with ``i`` in sorted order).

    Returns:
        ``({stem: CameraEntry}, None, normalization (4, 4) or None)``.
    """
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: np.asarray(npz[k]) for k in npz.files}
    except (OSError, ValueError) as e:
        raise GroomfitError(f"{path}: cannot read ({one_line(e)})") from None
    ids = sorted(int(m.group(1)) for k in data if (m := re.fullmatch(r"world_mat_(\d+)", k)))
    if not ids:
        raise GroomfitError(f"{path}: no world_mat_<i> arrays")
    stems = sorted(images)
    if len(ids) != len(stems):
        raise GroomfitError(
            f"{path}: {len(ids)} world_mat_<i> but images/ has {len(stems)} photos "
            "(they pair by sorted order)"
        )
    entries: dict[str, CameraEntry] = {}
    normalization = None
    for i, stem in zip(ids, stems, strict=True):
        wm = data[f"world_mat_{i}"].astype(np.float64)
        if wm.shape not in ((3, 4), (4, 4)):
            raise view_error(stem, f"cameras.npz: world_mat_{i} must be 3x4 or 4x4, got {wm.shape}")
        check_finite(stem, f"cameras.npz world_mat_{i}", wm)
        K, R, t = _decompose_projection(stem, wm[:3, :4])
        check_finite(stem, f"cameras.npz world_mat_{i}", K, R, t)
        if f"scale_mat_{i}" in data and normalization is None:
            sm = data[f"scale_mat_{i}"].astype(np.float64)
            if sm.shape == (4, 4) and np.isfinite(sm).all():
                normalization = sm
        name = images[stem].name
        entries[stem] = CameraEntry(
            images[stem], lambda h, w, name=name, K=K, R=R, t=t: Camera(name, K, R, t, h, w)
        )
    return entries, None, normalization
