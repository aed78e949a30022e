"""Check that a groom USD file opens in Blender as hair curves.

Imports FILE into an empty Blender scene with Blender's own USD importer
(``bpy.ops.wm.usd_import``) and reports, as JSON: the Blender version, every
imported object with its type, and for each hair-curves object (type
``'CURVES'``, Blender's new hair curves, not the legacy ``'CURVE'``) its
number of curves (strands) and points, its radius range and its world-space
bounding box in Blender units (metres at the default unit scale). With
``--expect-strands N`` it exits 1 unless the hair-curves objects hold N
strands in all.

This script is standalone: it runs under a Python that has the ``bpy``
module (Blender as a Python module) and does not import groomfit. Install
bpy in a scratch virtual environment outside the repository; bpy wheels are
built for one Python version each (bpy 4.0-4.2 are for Python 3.10/3.11,
4.2 is the one checked here; the wheel is about 520 MB)::

    python3.11 -m venv /tmp/bpy-venv
    /tmp/bpy-venv/bin/pip install 'bpy==4.2.0'

Then write a groom with groomfit and check it::

    .venv/bin/groomfit synth --category bob --seed 0 --roots guide -o /tmp/bob.usdc
    /tmp/bpy-venv/bin/python benchmarks/check_blender.py /tmp/bob.usdc --expect-strands 320 --json

Exit status: 0 when it imported and the strand count matches (or none was
expected), 1 when there is no hair-curves object or the count differs, 2 when
the import itself failed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time


@contextlib.contextmanager
def _quiet_stdout():
    """Send what Blender prints on fd 1 (from C, so sys.stdout can't catch it) to stderr."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


CURVE_TYPES = {0: "CATMULL_ROM", 1: "POLY", 2: "BEZIER", 3: "NURBS"}  # Blender's curve_type


def _curve_types(obj):
    """Blender curve types present (POLY for USD linear curves); CATMULL_ROM when unset."""
    attr = obj.data.attributes.get("curve_type")
    if attr is None:
        return ["CATMULL_ROM"]
    import numpy as np

    v = np.empty(len(obj.data.curves), dtype=np.int8)
    attr.data.foreach_get("value", v)
    return [CURVE_TYPES.get(int(t), str(int(t))) for t in np.unique(v)]


def _world_bbox(obj, n_points: int):
    """World-space (min, max) of a Curves object's point positions."""
    import numpy as np

    if n_points == 0:
        return None
    pos = np.empty(n_points * 3, dtype=np.float32)
    obj.data.points.foreach_get("position", pos)
    pos = pos.reshape(-1, 3).astype(np.float64)
    m = np.array(obj.matrix_world, dtype=np.float64)  # 4x4, acts on column vectors
    world = pos @ m[:3, :3].T + m[:3, 3]
    return world.min(axis=0).tolist(), world.max(axis=0).tolist()


def _radius_range(obj, n_points: int):
    import numpy as np

    attr = obj.data.attributes.get("radius")
    if attr is None or n_points == 0:
        return None
    r = np.empty(n_points, dtype=np.float32)
    attr.data.foreach_get("value", r)
    return [float(r.min()), float(r.max())]


def _stage_units(path: str):
    """The stage's metersPerUnit and upAxis, where this Python also has pxr (bpy 4.2 does not).

    Blender 4.2's importer converts Y-up to Z-up but does not apply metersPerUnit:
    a file in centimetres shows 100x too large there (groomfit writes metres by default).
    """
    try:
        from pxr import Usd, UsdGeom
    except ImportError:
        return None
    stage = Usd.Stage.Open(os.path.abspath(path))
    return {
        "metersPerUnit": UsdGeom.GetStageMetersPerUnit(stage),
        "upAxis": str(UsdGeom.GetStageUpAxis(stage)),
    }


def check(path: str, expect: int | None, verbose: bool = False) -> tuple[dict, int]:
    import bpy

    report: dict = {
        "file": os.path.abspath(path),
        "blender": bpy.app.version_string,
    }
    # Blender prints its own chatter on stdout; keep our stdout pure JSON.
    quiet = contextlib.nullcontext() if verbose else _quiet_stdout()
    with quiet:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        before = set(bpy.data.objects)
        t0 = time.perf_counter()
        try:
            result = bpy.ops.wm.usd_import(filepath=os.path.abspath(path))
        except RuntimeError as e:  # the operator reports errors as RuntimeError
            result = {"ERROR: " + str(e).strip()}
        seconds = time.perf_counter() - t0
        bpy.context.view_layer.update()
    report["stage"] = _stage_units(path)
    report["import_result"] = sorted(result)
    report["import_seconds"] = round(seconds, 3)
    report["unit_scale"] = bpy.context.scene.unit_settings.scale_length
    objects = []
    strands = points = 0
    for obj in sorted(set(bpy.data.objects) - before, key=lambda o: o.name):
        entry = {
            "name": obj.name,
            "type": obj.type,
            "parent": obj.parent.name if obj.parent else None,
        }
        if obj.type == "CURVES":
            nc, npt = len(obj.data.curves), len(obj.data.points)
            strands += nc
            points += npt
            entry.update(
                curves=nc,
                points=npt,
                curve_types=_curve_types(obj),
                radius=_radius_range(obj, npt),
                attributes=sorted(
                    a.name for a in obj.data.attributes if not a.name.startswith(".")
                ),
            )
            bbox = _world_bbox(obj, npt)
            if bbox is not None:
                lo, hi = bbox
                entry["bbox_min"] = [round(v, 6) for v in lo]
                entry["bbox_max"] = [round(v, 6) for v in hi]
                entry["bbox_size"] = [round(b - a, 6) for a, b in zip(lo, hi, strict=True)]
        elif obj.type == "CURVE":  # legacy curves: counted, but not hair
            entry["splines"] = len(obj.data.splines)
        objects.append(entry)
    report["objects"] = objects
    report["hair_curves_objects"] = sum(o["type"] == "CURVES" for o in objects)
    report["strands"] = strands
    report["points"] = points
    report["expected_strands"] = expect
    if not any(r == "FINISHED" for r in result):
        report["ok"] = False
        return report, 2
    ok = report["hair_curves_objects"] > 0 and (expect is None or strands == expect)
    report["ok"] = ok
    return report, 0 if ok else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("file", help="a .usd, .usda or .usdc groom")
    ap.add_argument(
        "--expect-strands",
        type=int,
        default=None,
        metavar="N",
        help="exit 1 unless the hair curves hold N strands in all",
    )
    ap.add_argument("--json", action="store_true", help="print only the JSON report")
    ap.add_argument(
        "--verbose",
        action="store_true",
        help="let Blender's own output through on stdout (else it goes to stderr)",
    )
    args = ap.parse_args(argv)
    if not os.path.exists(args.file):
        print(f"check_blender: {args.file}: no such file", file=sys.stderr)
        return 2
    try:
        import bpy  # noqa: F401
    except ImportError as e:
        print(f"check_blender: this Python has no bpy ({e}); see the docstring", file=sys.stderr)
        return 2
    report, rc = check(args.file, args.expect_strands, verbose=args.verbose)
    if args.json:
        print(json.dumps(report))
    else:
        print(json.dumps(report, indent=2))
        if rc == 1:
            print(
                f"check_blender: expected {args.expect_strands} strands as hair curves, "
                f"got {report['strands']} in {report['hair_curves_objects']} CURVES object(s)",
                file=sys.stderr,
            )
    sys.stdout.flush()
    return rc


if __name__ == "__main__":
    sys.exit(main())
