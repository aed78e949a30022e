"""USD and Alembic files as DCC tools and engines read them."""

import numpy as np
import pytest

from prior.formats import alembic, write_curves
from prior.strands import Strands
from tests.conftest import random_curves


@pytest.fixture
def groom100():
    """Guide-like strands of 100 points with root UVs and no widths."""
    c = random_curves(np.random.default_rng(5), n=40, extras=False)
    s = Strands.from_curves(c)
    s.root_uv = s.points.new_tensor(np.random.default_rng(0).uniform(size=(40, 2)))
    return s.to_curves(guide=True)


def test_usd_is_linear_basis_curves_with_widths(tmp_path, groom100):
    from pxr import Usd, UsdGeom

    path = tmp_path / "groom.usda"
    write_curves(path, groom100, units="cm")
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    prims = [p for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves)]
    assert len(prims) == 1
    curves = UsdGeom.BasisCurves(prims[0])
    assert curves.GetTypeAttr().Get() == UsdGeom.Tokens.linear
    counts = np.asarray(curves.GetCurveVertexCountsAttr().Get())
    assert len(counts) == 40 and (counts == 100).all()
    widths = np.asarray(curves.GetWidthsAttr().Get())
    assert len(widths) == 4000 and (widths > 0).all()
    assert curves.GetWidthsInterpolation() == UsdGeom.Tokens.vertex
    pts = np.asarray(curves.GetPointsAttr().Get())
    np.testing.assert_allclose(pts, groom100.points * 100, rtol=1e-6)
    api = UsdGeom.PrimvarsAPI(prims[0])
    assert api.GetPrimvar("groom_root_uv").GetInterpolation() == UsdGeom.Tokens.uniform
    assert (np.asarray(api.GetPrimvar("groom_guide").Get()) == 1).all()


def test_usd_reader_applies_prim_transforms(tmp_path, groom100):
    from pxr import Gf, Usd, UsdGeom

    from prior.formats import read_curves

    path = tmp_path / "moved.usda"
    write_curves(path, groom100)
    stage = Usd.Stage.Open(str(path))
    UsdGeom.Xformable(stage.GetPrimAtPath("/Groom")).AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    stage.GetRootLayer().Save()
    back = read_curves(path)
    np.testing.assert_allclose(back.points, groom100.points + [1, 2, 3], atol=1e-6)


@pytest.mark.skipif(not alembic.available(), reason="alembic3d not installed")
def test_alembic_follows_unreal_groom_schema(tmp_path, groom100):
    import imath  # noqa: F401
    from alembic3d import Abc, AbcGeom

    path = tmp_path / "groom.abc"
    write_curves(path, groom100, units="cm")
    archive = Abc.IArchive(str(path))
    obj = archive.getTop().getChild(0)
    assert AbcGeom.ICurves.matches(obj.getHeader())
    schema = AbcGeom.ICurves(obj, Abc.WrapExistingFlag.kWrapExisting).getSchema()
    sample = schema.getValue()
    assert sample.getType() == AbcGeom.CurveType.kLinear
    assert sample.getBasis() == AbcGeom.BasisType.kNoBasis
    assert (np.asarray(sample.getCurvesNumVertices()) == 100).all()
    arb = schema.getArbGeomParams()
    names = {arb.getPropertyHeader(i).getName() for i in range(arb.getNumProperties())}
    assert {
        "groom_version_major",
        "groom_version_minor",
        "groom_width",
        "groom_root_uv",
        "groom_guide",
    } <= names
    pts = np.asarray(sample.getPositions())
    np.testing.assert_allclose(pts, groom100.points * 100, rtol=1e-6)
