"""``groomfit head -o FILE [--scalp]``: export the template head (and its scalp)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prior import GroomfitError
from prior.formats.common import atomic_output, check_units
from prior.formats.ply import write_elements
from prior.head import DENSE_RES, GUIDE_RES, template_head

MESH_EXTENSIONS = (".obj", ".ply", ".stl", ".glb", ".off")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "head",
        help="export the template head mesh (and scalp roots)",
        description="Write the template head mesh. With --scalp, also write the scalp roots "
        "of the 24x32 guide map and the 216x288 dense map as PLY point clouds "
        "(position, normal, uv, row, col) beside it.",
    )
    p.add_argument(
        "-o", "--output", required=True, type=Path, help=f"mesh file ({', '.join(MESH_EXTENSIONS)})"
    )
    p.add_argument(
        "--scalp", action="store_true", help="also write <stem>_scalp_24x32.ply and _216x288.ply"
    )
    p.add_argument(
        "--units", default="m", choices=["m", "cm", "mm"], help="units of the written files"
    )
    p.add_argument("--json", action="store_true", help="print measurements as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    from apps.output import print_json

    out: Path = args.output
    if out.suffix.lower() not in MESH_EXTENSIONS:
        raise GroomfitError(
            f"{out}: unknown mesh extension; use one of {', '.join(MESH_EXTENSIONS)}"
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    scale = check_units(args.units)
    head = template_head()
    mesh = head.mesh.copy()
    mesh.apply_scale(1.0 / scale)
    with atomic_output(out) as tmp:
        mesh.export(tmp, file_type=out.suffix.lower().lstrip("."))
    written = [str(out)]
    counts = {}
    if args.scalp:
        for res in (GUIDE_RES, DENSE_RES):
            scalp = head.scalp(res)
            pos, nrm, uv = scalp.roots()
            rows, cols = np.nonzero(scalp.mask)
            pos = pos / scale
            path = out.with_name(f"{out.stem}_scalp_{res[0]}x{res[1]}.ply")
            write_elements(
                path,
                {
                    "vertex": {
                        "x": pos[:, 0].astype("f4"),
                        "y": pos[:, 1].astype("f4"),
                        "z": pos[:, 2].astype("f4"),
                        "nx": nrm[:, 0].astype("f4"),
                        "ny": nrm[:, 1].astype("f4"),
                        "nz": nrm[:, 2].astype("f4"),
                        "u": uv[:, 0].astype("f4"),
                        "v": uv[:, 1].astype("f4"),
                        "row": rows.astype("i4"),
                        "col": cols.astype("i4"),
                    }  # fmt: skip
                },
                comments=(f"groomfit units={args.units}", f"scalp map {res[0]}x{res[1]}"),
            )
            written.append(str(path))
            counts[f"scalp_texels_{res[0]}x{res[1]}"] = scalp.num_roots
    m = head.measurements()
    summary = {
        "breadth_m": m["breadth_m"],
        "length_m": m["length_m"],
        "vertex_to_chin_m": m["vertex_to_chin_m"],
        "vertices": len(mesh.vertices),
        "faces": len(mesh.faces),
        "watertight": bool(mesh.is_watertight),
        "files": written,
        **counts,
    }
    if args.json:
        print_json(summary)
    else:
        print(
            f"template head: {summary['vertices']} vertices, breadth {m['breadth_m'] * 100:.1f} cm, "
            f"length {m['length_m'] * 100:.1f} cm, vertex-to-chin {m['vertex_to_chin_m'] * 100:.1f} cm"
        )
        for k, v in counts.items():
            print(f"{k}: {v}")
        for f in written:
            print(f"wrote {f}")
    return 0
