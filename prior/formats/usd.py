"""USD BasisCurves (``.usd``, ``.usda``, ``.usdc``) through usd-core.

Written as one ``BasisCurves`` prim ``/Groom/<name>`` with ``type = linear``,
``wrap = nonperiodic``, ``curveVertexCounts``, ``points``, per-vertex
``widths`` (a default hair width when the groom has none), ``extent`` and,
when known, the uniform primvars ``groom_root_uv`` (float2) and
``groom_guide`` (int, 1 for guides). The stage says ``upAxis = Y`` and its
``metersPerUnit``.

Reading gathers every BasisCurves prim on the stage, in world space (prim
transforms applied) and converted from the stage's ``metersPerUnit``.
"""

from __future__ import annotations

import numpy as np

from prior.formats.common import FormatError, atomic_output, checked_curves, library_error
from prior.formats.native import quiet_stderr
from prior.strands import Curves

EXTENSIONS = (".usd", ".usda", ".usdc")
DEFAULT_WIDTH_M = 7e-5  # a typical human hair diameter, used when a groom has no widths


def _pxr():
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    except ImportError as e:  # pragma: no cover - usd-core is a dependency
        raise FormatError("usd", f"usd-core is not installed ({e})") from None
    return Gf, Sdf, Usd, UsdGeom, Vt


def write(path, curves: Curves, scale: float, prim_name: str = "Strands") -> None:
    _pxr()
    from pxr import Tf

    with atomic_output(path) as tmp:
        try:
            _write_stage(tmp, curves, scale, prim_name)
        except Tf.ErrorException as e:
            raise FormatError(path, f"USD cannot write it ({library_error(e)})") from None


def _write_stage(tmp, curves: Curves, scale: float, prim_name: str) -> None:
    Gf, Sdf, Usd, UsdGeom, Vt = _pxr()
    stage = Usd.Stage.CreateNew(str(tmp))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, scale)
    root = UsdGeom.Xform.Define(stage, "/Groom")
    stage.SetDefaultPrim(root.GetPrim())
    prim = UsdGeom.BasisCurves.Define(stage, f"/Groom/{prim_name}")
    prim.CreateTypeAttr(UsdGeom.Tokens.linear)
    prim.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
    pts = (curves.points.astype(np.float64) / scale).astype(np.float32)
    prim.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(curves.counts.astype(np.int32)))
    prim.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    widths = curves.widths
    if widths is None:
        widths = np.full(len(pts), DEFAULT_WIDTH_M, dtype=np.float32)
    prim.CreateWidthsAttr(Vt.FloatArray.FromNumpy((widths / scale).astype(np.float32)))
    prim.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    if len(pts):
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        prim.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
    api = UsdGeom.PrimvarsAPI(prim)
    if curves.root_uv is not None:
        pv = api.CreatePrimvar(
            "groom_root_uv", Sdf.ValueTypeNames.Float2Array, UsdGeom.Tokens.uniform
        )
        pv.Set(Vt.Vec2fArray.FromNumpy(curves.root_uv.astype(np.float32)))
    if curves.guide is not None:
        pv = api.CreatePrimvar("groom_guide", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform)
        pv.Set(Vt.IntArray.FromNumpy(curves.guide.astype(np.int32)))
    stage.GetRootLayer().Save()


def read(path) -> tuple[Curves, float | None]:
    _pxr()
    with quiet_stderr():  # usd-core prints its warnings on damaged files to fd 2
        return _read(path)


def _read(path) -> tuple[Curves, float | None]:
    _, _, Usd, UsdGeom, _ = _pxr()
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as e:  # pxr raises Tf.ErrorException with a long trace text
        first = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise FormatError(path, f"USD cannot open it ({first.strip()})") from None
    if stage is None:
        raise FormatError(path, "USD cannot open it")
    scale = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not (np.isfinite(scale) and scale > 0):
        raise FormatError(path, f"metersPerUnit is {scale:g}; it must be a positive number")
    parts = [_curves(path, prim) for prim in stage.Traverse() if prim.IsA(UsdGeom.BasisCurves)]
    parts = [c for c in parts if c is not None]
    if not parts:
        raise FormatError(path, "no BasisCurves prim with points on the stage")
    return Curves.cat(parts), scale


def _curves(path, prim) -> Curves | None:
    """The curves of one BasisCurves prim in world space (None: no points)."""
    _, _, _, UsdGeom, _ = _pxr()
    curves = UsdGeom.BasisCurves(prim)
    pts = curves.GetPointsAttr().Get()
    counts = curves.GetCurveVertexCountsAttr().Get()
    if pts is None or counts is None:
        return None
    where = str(prim.GetPath())
    pts = np.asarray(pts, dtype=np.float64)
    counts = np.asarray(counts, dtype=np.int64)
    if counts.ndim == 1 and (counts >= 1).all() and int(counts.sum()) != len(pts):
        raise FormatError(
            path, f"{where}: curveVertexCounts sum to {int(counts.sum())}, {len(pts)} points"
        )
    xf = np.asarray(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(0.0), dtype=np.float64)
    if not np.isfinite(xf).all() or abs(np.linalg.det(xf[:3, :3])) < 1e-30:
        raise FormatError(path, f"{where}: its transform is not invertible (a zero scale?)")
    if pts.ndim == 2 and pts.shape[1] == 3:
        pts = pts @ xf[:3, :3] + xf[3, :3]  # USD matrices act on row vectors
    api = UsdGeom.PrimvarsAPI(prim)
    uv = api.GetPrimvar("groom_root_uv")
    guide = api.GetPrimvar("groom_guide")
    return checked_curves(
        path,
        pts,
        counts,
        widths=_expand(curves.GetWidthsAttr().Get(), curves.GetWidthsInterpolation(), counts),
        root_uv=np.asarray(uv.Get()) if uv and uv.HasValue() else None,
        guide=np.asarray(guide.Get()).astype(bool) if guide and guide.HasValue() else None,
        where=where,
    )


def _expand(widths, interpolation, counts: np.ndarray) -> np.ndarray | None:
    """Per-vertex widths from USD's constant/uniform/vertex widths."""
    if widths is None or len(widths) == 0:
        return None
    w = np.asarray(widths, dtype=np.float32)
    total = int(counts.sum())
    if len(w) == total:
        return w
    if len(w) == 1:
        return np.full(total, w[0], dtype=np.float32)
    if len(w) == len(counts) and interpolation == "uniform":
        return np.repeat(w, counts)
    return None  # varying widths on cubic curves: not per vertex; drop them
