"""Alembic curves (``.abc``), optional: needs the ``alembic3d`` bindings
(``pip install groomfit[alembic]``).

Follows Unreal Engine's informal Alembic groom schema: one ``ICurves``
object with linear curves (``kLinear``, ``kNoBasis``, non-periodic),
per-vertex widths, and the arbitrary geometry parameters
``groom_version_major`` / ``groom_version_minor`` (int16, constant),
``groom_tool`` (string, constant), ``groom_width`` (float, vertex),
``groom_root_uv`` (float2, uniform) and ``groom_guide`` (int32, uniform).
Alembic stores no units; Unreal reads centimetres, so export with
``units="cm"`` for Unreal. On read, files without a ``groomfit_units``
parameter have their units guessed from size.
"""

from __future__ import annotations

import numpy as np

from prior.formats.common import (
    FormatError,
    atomic_output,
    checked_curves,
    library_error,
    units_note,
)
from prior.formats.native import in_child
from prior.strands import Curves

EXTENSIONS = (".abc",)


def available() -> bool:
    try:
        import alembic3d  # noqa: F401
        import imath  # noqa: F401
    except ImportError:
        return False
    return True


def _modules():
    try:
        import imath
        from alembic3d import Abc, AbcGeom
    except ImportError:
        raise FormatError(
            "alembic", "Alembic needs the optional extra: pip install 'groomfit[alembic]'"
        ) from None
    return Abc, AbcGeom, imath


def write(path, curves: Curves, scale: float, units: str, name: str = "strands") -> None:
    Abc, AbcGeom, imath = _modules()
    scope = AbcGeom.GeometryScope
    pts = np.ascontiguousarray(curves.points.astype(np.float64) / scale, dtype=np.float32)
    counts = np.ascontiguousarray(curves.counts, dtype=np.int32)
    widths = curves.widths
    if widths is None:
        from prior.formats.usd import DEFAULT_WIDTH_M

        widths = np.full(len(pts), DEFAULT_WIDTH_M, dtype=np.float32)
    widths = np.ascontiguousarray(widths / scale, dtype=np.float32)
    with atomic_output(path) as tmp:

        def _write() -> None:  # objects must be released before the file closes
            archive = Abc.OArchive(str(tmp))
            obj = AbcGeom.OCurves(archive.getTop(), name)
            schema = obj.getSchema()
            width_sample = AbcGeom.OFloatGeomParamSample(
                imath.FloatArrayFromBuffer(widths), scope.kVertexScope
            )
            sample = AbcGeom.OCurvesSchemaSample(
                imath.V3fArrayFromBuffer(pts),
                imath.IntArrayFromBuffer(counts),
                AbcGeom.CurveType.kLinear,
                AbcGeom.CurvePeriodicity.kNonPeriodic,
                width_sample,
                AbcGeom.OV2fGeomParamSample(),
                AbcGeom.ON3fGeomParamSample(),
                AbcGeom.BasisType.kNoBasis,
            )
            schema.set(sample)
            arb = schema.getArbGeomParams()

            def param(cls, sample_cls, key, values, sc, extent=1):
                p = cls(arb, key, False, sc, extent)
                p.set(sample_cls(values, sc))

            short = imath.ShortArray(1)
            short[0] = 1
            param(AbcGeom.OInt16GeomParam, AbcGeom.OInt16GeomParamSample,
                  "groom_version_major", short, scope.kConstantScope)  # fmt: skip
            minor = imath.ShortArray(1)
            minor[0] = 4
            param(AbcGeom.OInt16GeomParam, AbcGeom.OInt16GeomParamSample,
                  "groom_version_minor", minor, scope.kConstantScope)  # fmt: skip
            for key, text in (("groom_tool", "groomfit"), ("groomfit_units", units)):
                s = imath.StringArray(1)
                s[0] = text
                param(AbcGeom.OStringGeomParam, AbcGeom.OStringGeomParamSample,
                      key, s, scope.kConstantScope)  # fmt: skip
            param(AbcGeom.OFloatGeomParam, AbcGeom.OFloatGeomParamSample, "groom_width",
                  imath.FloatArrayFromBuffer(widths), scope.kVertexScope)  # fmt: skip
            if curves.root_uv is not None:
                uv = np.ascontiguousarray(curves.root_uv, dtype=np.float32)
                param(AbcGeom.OV2fGeomParam, AbcGeom.OV2fGeomParamSample, "groom_root_uv",
                      imath.V2fArrayFromBuffer(uv), scope.kUniformScope)  # fmt: skip
            if curves.guide is not None:
                g = np.ascontiguousarray(curves.guide, dtype=np.int32)
                param(AbcGeom.OInt32GeomParam, AbcGeom.OInt32GeomParamSample, "groom_guide",
                      imath.IntArrayFromBuffer(g), scope.kUniformScope)  # fmt: skip

        try:
            _write()
        except RuntimeError as e:  # Alembic's C++ exceptions
            raise FormatError(path, f"Alembic cannot write it ({library_error(e)})") from None


def read(path) -> tuple[Curves, float | None]:
    """Curves in file units and the file's metres per unit (None if unknown).

    Read in a child process: Ogawa can segfault on a damaged file.
    """
    _modules()
    return in_child(path, "Alembic", _read, path)


def _read(path) -> tuple[Curves, float | None]:
    Abc, AbcGeom, _ = _modules()
    try:
        archive = Abc.IArchive(str(path))
    except Exception as e:
        raise FormatError(
            path, f"Alembic cannot open it ({str(e).strip() or type(e).__name__})"
        ) from None
    parts, units = [], None
    stack = [archive.getTop()]
    while stack:
        obj = stack.pop()
        stack.extend(obj.getChild(i) for i in range(obj.getNumChildren()))
        if not AbcGeom.ICurves.matches(obj.getHeader()):
            continue
        schema = AbcGeom.ICurves(obj, Abc.WrapExistingFlag.kWrapExisting).getSchema()
        sample = schema.getValue()
        pts = np.array(sample.getPositions(), dtype=np.float32).reshape(-1, 3)
        counts = np.array(sample.getCurvesNumVertices(), dtype=np.int64)
        where = obj.getFullName()
        if (counts >= 1).all() and int(counts.sum()) != len(pts):
            raise FormatError(path, f"{where}: vertex counts do not match positions")
        widths = None
        wp = schema.getWidthsParam()
        if wp.valid():
            w = np.array(wp.getExpandedValue().getVals(), dtype=np.float32)
            widths = w if len(w) == len(pts) else (np.full(len(pts), w[0]) if len(w) == 1 else None)
        root_uv, guide, file_units = _arb_params(schema.getArbGeomParams(), len(counts))
        units = file_units or units
        parts.append(
            checked_curves(
                path, pts, counts, widths=widths, root_uv=root_uv, guide=guide, where=where
            )
        )
    if not parts:
        raise FormatError(path, "no curves object in the Alembic archive")
    return Curves.cat(parts), units_note(path, units)


def _arb_params(arb, n_curves: int) -> tuple[np.ndarray | None, np.ndarray | None, str | None]:
    """``groom_root_uv`` ``(M, 2)``, ``groom_guide`` ``(N,)`` (one constant flag is
    spread over the ``n_curves``) and ``groomfit_units`` of one curves object."""
    _, AbcGeom, _ = _modules()
    root_uv = guide = units = None
    if not arb.valid():
        return root_uv, guide, units
    names = [arb.getPropertyHeader(i).getName() for i in range(arb.getNumProperties())]
    if "groom_root_uv" in names:
        p = AbcGeom.IV2fGeomParam(arb, "groom_root_uv")
        root_uv = np.array(p.getExpandedValue().getVals(), dtype=np.float32).reshape(-1, 2)
    if "groom_guide" in names:
        p = AbcGeom.IInt32GeomParam(arb, "groom_guide")
        guide = np.array(p.getExpandedValue().getVals()).astype(bool)
        if len(guide) == 1:
            guide = np.full(n_curves, bool(guide[0]))
    if "groomfit_units" in names:
        p = AbcGeom.IStringGeomParam(arb, "groomfit_units")
        vals = p.getExpandedValue().getVals()
        units = str(vals[0]) if len(vals) else ""
    return root_uv, guide, units
