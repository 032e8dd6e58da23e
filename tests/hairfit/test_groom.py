"""Grooms: strands bound to a scalp, and how USD, Alembic and the raw formats carry units, axes, root UVs,
colour and guides."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hairfit.errors import HairFormatError
from hairfit.formats import read_strands, write_groom, write_strands
from hairfit.formats.groom import DEFAULT_WIDTH_MM, ExportFrame, Groom, bind_groom, pick_guides, scalp_uv, strand_widths
from hairfit.formats.usd import GUIDES_PATH, PRIM_PATH, SCALP_PATH
from hairfit.head import scalp_mesh
from hairfit.mesh import TriangleMesh
from hairfit.strands import StrandSet

RADIUS = 90.0


@pytest.fixture
def scalp() -> TriangleMesh:
    return scalp_mesh(np.zeros(3), RADIUS)


@pytest.fixture
def hanging(scalp: TriangleMesh) -> StrandSet:
    """200 strands rooted at scalp vertices, hanging 150 mm down."""
    rng = np.random.default_rng(1)
    roots = scalp.vertices[rng.choice(len(scalp.vertices), 200, replace=False)].astype(np.float64)
    t = np.linspace(0.0, 150.0, 16)
    pts = roots[:, None, :] + np.array([0.0, -1.0, 0.0]) * t[None, :, None]
    return StrandSet.from_counts(pts.reshape(-1, 3), [16] * 200)


def test_frame_maps_units_and_up_and_back() -> None:
    p = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 10.0]])
    z_cm = ExportFrame("cm", "z")
    np.testing.assert_allclose(z_cm.points(p), [[0.1, -0.3, 0.2], [-0.4, -1.0, 0.05]], rtol=1e-6)
    np.testing.assert_allclose(z_cm.to_mm(z_cm.points(p)), p, rtol=1e-6)
    face = ExportFrame("m", "z").points(np.array([[0.0, 0.0, 100.0]]))[0]
    assert face[1] < 0 and abs(face[2]) < 1e-9  # the face looks along -y, Blender's front
    assert ExportFrame.parse("hairbooth " + z_cm.describe()) == z_cm
    assert ExportFrame.parse("golden") is None
    with pytest.raises(HairFormatError, match="unknown units"):
        ExportFrame("km")


def test_root_uvs_match_the_scalp_uv_map(scalp: TriangleMesh, hanging: StrandSet) -> None:
    g = bind_groom(hanging, scalp)
    uv = scalp_uv(scalp)
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    # every root sits on a vertex: its UV is that vertex's, its scalp position the vertex itself
    idx = np.argmin(((hanging.roots[:, None, :] - scalp.vertices[None, :, :]) ** 2).sum(-1), axis=1)
    np.testing.assert_allclose(g.root_uv, uv[idx], atol=1e-4)
    np.testing.assert_allclose(g.root_position, scalp.vertices[idx], atol=1e-3)
    crown = np.argmax(scalp.vertices[:, 1])
    np.testing.assert_allclose(uv[crown], [0.5, 0.5], atol=0.05)
    front = np.argmax(scalp.vertices[:, 2])
    assert uv[front, 1] > 0.8  # the face side toward v = 1


def test_scalp_uv_uses_the_meshes_own(scalp: TriangleMesh) -> None:
    n = len(scalp.vertices)
    own = TriangleMesh(scalp.vertices, scalp.faces, {"s": np.linspace(0, 1, n), "t": np.full(n, 0.25)})
    np.testing.assert_allclose(scalp_uv(own)[:, 1], 0.25)


def test_guides_spread_over_the_scalp(hanging: StrandSet) -> None:
    gi = pick_guides(hanging, 10)
    assert len(np.unique(gi)) == 10
    roots = hanging.roots[gi]
    d = np.linalg.norm(roots[:, None] - roots[None], axis=-1) + np.eye(10) * 1e9
    assert d.min() > 30.0  # farthest-point sampling: no two guides crowd together on a 90 mm scalp
    assert len(bind_groom(hanging).guides) == 2  # 1 % by default


def test_widths_taper_root_to_tip(hanging: StrandSet) -> None:
    w = strand_widths(hanging)
    assert w[0] == pytest.approx(DEFAULT_WIDTH_MM)
    assert w[15] < w[0] and np.all(np.diff(w[:16]) < 0)


def test_usd_groom_layout(tmp_path: Path, scalp: TriangleMesh, hanging: StrandSet) -> None:
    from pxr import Usd, UsdGeom

    colour = np.tile(np.array([[0.3, 0.2, 0.1]], np.float32), (hanging.n_strands, 1))
    g = bind_groom(hanging, scalp, strand_color=colour, guides=5)
    write_groom(tmp_path / "g.usda", g, units="cm", up="z")
    stage = Usd.Stage.Open(str(tmp_path / "g.usda"))
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert Usd.ModelAPI(stage.GetDefaultPrim()).GetKind() == "component"
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath(PRIM_PATH))
    st = UsdGeom.PrimvarsAPI(curves).GetPrimvar("st")
    assert st.GetInterpolation() == "uniform" and str(st.GetTypeName()) == "texCoord2f[]"
    np.testing.assert_allclose(np.asarray(st.Get()), g.root_uv, atol=1e-6)
    for name in ("rootPosition", "strandId", "displayColor"):
        assert UsdGeom.PrimvarsAPI(curves).GetPrimvar(name).GetInterpolation() == "uniform"
    ext = np.asarray(curves.GetExtentAttr().Get())
    pts = np.asarray(curves.GetPointsAttr().Get())
    assert np.all(ext[0] <= pts.min(0)) and np.all(ext[1] >= pts.max(0))
    guides = UsdGeom.BasisCurves(stage.GetPrimAtPath(GUIDES_PATH))
    assert guides.GetPurposeAttr().Get() == "guide" and len(guides.GetCurveVertexCountsAttr().Get()) == 5
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(SCALP_PATH))
    assert len(mesh.GetFaceVertexCountsAttr().Get()) == len(scalp.faces)
    # read back: mm, +y up, guides left out
    back = read_strands(tmp_path / "g.usda")
    assert back.n_strands == hanging.n_strands
    np.testing.assert_allclose(back.points, hanging.points, atol=1e-3)


def test_alembic_groom_attributes(tmp_path: Path, scalp: TriangleMesh, hanging: StrandSet) -> None:
    from alembic3d import Abc, AbcGeom

    g = bind_groom(hanging, scalp, strand_color=np.full((hanging.n_strands, 3), 0.5, np.float32), guides=4)
    write_groom(tmp_path / "g.abc", g)
    top = Abc.IArchive(str(tmp_path / "g.abc")).getTop()
    groom = top.getChild("groom")
    shape = groom.getChild("strands").getChild("strandsShape")
    schema = AbcGeom.ICurves(shape, Abc.WrapExistingFlag.kWrapExisting).getSchema()
    arb = schema.getArbGeomParams()
    names = {arb.getPropertyHeader(i).getName() for i in range(arb.getNumProperties())}
    assert {"groom_root_uv", "groom_color", "groom_guide", "groom_group_id", "groom_id", "groom_version_major"} <= names
    uv = np.array(AbcGeom.IV2fGeomParam(arb, "groom_root_uv").getExpandedValue().getVals())
    np.testing.assert_allclose(uv, g.root_uv, atol=1e-6)
    pts = np.array(schema.getValue().getPositions())
    np.testing.assert_allclose(pts, hanging.points / 1000.0, atol=1e-6)  # metres, Y-up by default
    guides = groom.getChild("guides").getChild("guidesShape")
    garb = AbcGeom.ICurves(guides, Abc.WrapExistingFlag.kWrapExisting).getSchema().getArbGeomParams()
    assert int(AbcGeom.IInt16GeomParam(garb, "groom_guide").getExpandedValue().getVals()[0]) == 1
    assert groom.getChild("scalp").valid()
    back = read_strands(tmp_path / "g.abc")  # guides left out, back to mm
    assert back.n_strands == hanging.n_strands
    np.testing.assert_allclose(back.points, hanging.points, atol=1e-3)


@pytest.mark.parametrize("ext", [".hair", ".ply", ".usdc", ".abc"])
def test_units_and_axes_travel_with_the_file(tmp_path: Path, hanging: StrandSet, ext: str) -> None:
    path = tmp_path / f"z{ext}"
    write_strands(path, hanging, units="m", up="z")
    back = read_strands(path)
    np.testing.assert_allclose(back.points, hanging.points, atol=1e-2)


def test_raw_formats_name_their_frame(tmp_path: Path, hanging: StrandSet) -> None:
    from hairfit.formats.hair import HEADER
    from hairfit.ply import read_ply

    write_strands(tmp_path / "a.hair", hanging, units="cm")
    info = HEADER.unpack_from((tmp_path / "a.hair").read_bytes())[-1].rstrip(b"\0").decode()
    assert info == "hairbooth units=cm up=+y front=+z"
    write_strands(tmp_path / "a.ply", hanging)
    _, comments = read_ply(tmp_path / "a.ply")
    assert any("units=mm up=+y front=+z" in c for c in comments)


def test_groom_checks_its_arrays(hanging: StrandSet) -> None:
    with pytest.raises(HairFormatError, match="root_uv"):
        Groom(hanging, root_uv=np.zeros((3, 2)))
