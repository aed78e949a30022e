"""Head meshes from any format trimesh reads (OBJ, PLY, STL, GLB, OFF, ...).

Only geometry is kept: materials and textures are dropped (they would need
Pillow and mean nothing to groomfit), scene node transforms are applied and
every part is merged into one mesh.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prior import GroomfitError

__all__ = ["read_mesh"]


def read_mesh(path: str | Path):
    """A ``trimesh.Trimesh`` of every triangle in ``path`` (file units, no
    processing: vertex order is kept)."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise GroomfitError(f"{path}: no such file")
    try:
        loaded = trimesh.load(path, process=False, skip_materials=True)
    except Exception as e:  # trimesh raises many types for bad files
        raise GroomfitError(f"{path}: cannot read the mesh ({type(e).__name__}: {e})") from None
    parts = []
    if isinstance(loaded, trimesh.Scene):
        for node in loaded.graph.nodes_geometry:
            transform, name = loaded.graph[node]
            geom = loaded.geometry[name]
            if not hasattr(geom, "faces"):
                continue
            v = np.asarray(geom.vertices, dtype=np.float64)
            v = v @ transform[:3, :3].T + transform[:3, 3]
            parts.append((v, np.asarray(geom.faces)))
    elif hasattr(loaded, "faces"):
        parts.append((np.asarray(loaded.vertices, np.float64), np.asarray(loaded.faces)))
    parts = [(v, f) for v, f in parts if len(f)]
    if not parts:
        raise GroomfitError(f"{path}: the file has no triangles")
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    vertices = np.concatenate([v for v, _ in parts])
    faces = np.concatenate([f + o for (_, f), o in zip(parts, offsets, strict=True)])
    if not np.isfinite(vertices).all():
        raise GroomfitError(f"{path}: the mesh has non-finite vertices")
    return trimesh.Trimesh(vertices, faces, process=False)
