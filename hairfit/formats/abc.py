"""Strands as an Alembic groom (``.abc``) for Unreal Engine, Blender, Houdini and Maya, through ``alembic3d``
(PyAlembic bindings of the Alembic library).

Layout::

    /groom                  Xform; user property ``hairbooth_frame`` = "units=m up=+y front=+z"
    /groom/strands/strandsShape   Curves, linear, non-periodic: every strand
    /groom/guides/guidesShape     Curves: the guide strands (copies of some strands), ``groom_guide = 1``
    /groom/scalp/scalpShape       PolyMesh: the scalp, with UVs

Curves carry per-vertex ``widths`` (diameters, root to tip) and Epic's groom attributes
("Alembic for Grooms" specification) as arbitrary geometry parameters: ``groom_version_major``/``minor``
(int16, constant), ``groom_tool`` (string), ``groom_guide`` (int16, constant: 0 strands, 1 guides),
``groom_group_id`` (int32, constant 0: one group), ``groom_id`` (int32, uniform: the strand's index),
``groom_root_uv`` (float2, uniform: the root's UV on the scalp) and ``groom_color`` (colour, uniform: linear
RGB). Unreal converts the curves' widths into its ``groom_width``.

Alembic has no units. :data:`DEFAULT_FRAME` is metres, Y-up, the convention Blender's and Houdini's importers
read at true size. Unreal reads centimetres, Y-up (its importer's default rotation turns Y-up into Z-up):
write with ``units="cm"`` (``hairbooth convert … --units cm``), or import a metre file with Scale 100.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hairfit.errors import HairFormatError, StrandError
from hairfit.formats.groom import ExportFrame, Groom, strand_widths
from hairfit.strands import StrandSet

__all__ = ["DEFAULT_FRAME", "read_abc", "write_abc"]

DEFAULT_FRAME = ExportFrame("m", "y")
GROOM_VERSION = (1, 4)


def _arrays() -> tuple[Any, Any, Any]:
    try:
        import imath
        from alembic3d import Abc, AbcGeom
    except ImportError as exc:  # pragma: no cover - alembic3d is a dependency
        raise HairFormatError(".abc", "Alembic needs the alembic3d package (pip install alembic3d)") from exc
    return imath, Abc, AbcGeom


def _curves(parent: Any, name: str, strands: StrandSet, frame: ExportFrame, *, guide: bool, ids: np.ndarray,
            root_uv: np.ndarray | None, color: np.ndarray | None) -> None:
    imath, _, AbcGeom = _arrays()
    scope = AbcGeom.GeometryScope
    xf = AbcGeom.OXform(parent, name)
    obj = AbcGeom.OCurves(xf, name + "Shape")
    schema = obj.getSchema()
    pts = imath.V3fArrayFromBuffer(frame.points(strands.points))
    counts = imath.IntArrayFromBuffer(np.ascontiguousarray(strands.counts, dtype=np.int32))
    widths = AbcGeom.OFloatGeomParamSample(
        imath.FloatArrayFromBuffer(np.ascontiguousarray(strand_widths(strands) * np.float32(frame.per_mm))), scope.kVertexScope)
    schema.set(AbcGeom.OCurvesSchemaSample(pts, counts, AbcGeom.CurveType.kLinear, AbcGeom.CurvePeriodicity.kNonPeriodic,
                                           widths, AbcGeom.OV2fGeomParamSample(), AbcGeom.ON3fGeomParamSample(),
                                           AbcGeom.BasisType.kNoBasis))
    arb = schema.getArbGeomParams()

    def param(cls: str, key: str, values: Any, sc: Any) -> None:
        p = getattr(AbcGeom, f"O{cls}GeomParam")(arb, key, False, sc, 1)
        p.set(getattr(AbcGeom, f"O{cls}GeomParamSample")(values, sc))

    def shorts(v: int) -> Any:
        a = imath.ShortArray(1)
        a[0] = v
        return a

    param("Int16", "groom_version_major", shorts(GROOM_VERSION[0]), scope.kConstantScope)
    param("Int16", "groom_version_minor", shorts(GROOM_VERSION[1]), scope.kConstantScope)
    param("Int16", "groom_guide", shorts(1 if guide else 0), scope.kConstantScope)
    param("Int32", "groom_group_id", imath.IntArrayFromBuffer(np.zeros(1, np.int32)), scope.kConstantScope)
    param("Int32", "groom_id", imath.IntArrayFromBuffer(np.ascontiguousarray(ids, dtype=np.int32)), scope.kUniformScope)
    tool = imath.StringArray(1)
    tool[0] = "hairbooth"
    param("String", "groom_tool", tool, scope.kConstantScope)
    if root_uv is not None:
        param("V2f", "groom_root_uv", imath.V2fArrayFromBuffer(np.ascontiguousarray(root_uv, dtype=np.float32)),
              scope.kUniformScope)
    # per-point colour when the strands carry it, else one colour per strand
    rgb, sc = (strands.color, scope.kVertexScope) if strands.color is not None else (color, scope.kUniformScope)
    if rgb is not None:
        param("C3f", "groom_color", imath.C3fArray(imath.V3fArrayFromBuffer(np.ascontiguousarray(rgb, dtype=np.float32))), sc)


def write_abc(path: str | Path, groom: Groom | StrandSet, frame: ExportFrame | None = None) -> None:
    """Write ``groom`` (or bare strands) as an Alembic groom (see the module doc), atomically."""
    imath, Abc, AbcGeom = _arrays()
    g = groom if isinstance(groom, Groom) else Groom(groom)
    frame = frame or DEFAULT_FRAME
    path = Path(path)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    archive = Abc.OArchive(str(tmp))
    top = AbcGeom.OXform(archive.getTop(), "groom")
    user = top.getSchema().getUserProperties()
    Abc.OStringProperty(user, "hairbooth_frame").setValue(frame.describe())
    colors = g.colors()
    n = g.strands.n_strands
    _curves(top, "strands", g.strands, frame, guide=False, ids=np.arange(n), root_uv=g.root_uv, color=colors)
    if g.guides is not None and len(g.guides):
        gi = np.asarray(g.guides, dtype=np.int64)
        _curves(top, "guides", g.strands.select(gi), frame, guide=True, ids=gi,
                root_uv=None if g.root_uv is None else g.root_uv[gi], color=None if colors is None else colors[gi])
    if g.scalp is not None and len(g.scalp.faces):
        xf = AbcGeom.OXform(top, "scalp")
        mesh = AbcGeom.OPolyMesh(xf, "scalpShape")
        # Alembic faces wind clockwise (Maya's convention is reversed on export): flip so normals face out
        faces = np.ascontiguousarray(g.scalp.faces[:, ::-1], dtype=np.int32)
        uvs = AbcGeom.OV2fGeomParamSample()
        if g.scalp_uv is not None:
            uvs = AbcGeom.OV2fGeomParamSample(
                imath.V2fArrayFromBuffer(np.ascontiguousarray(g.scalp_uv[faces.ravel()], dtype=np.float32)),
                AbcGeom.GeometryScope.kFacevaryingScope)
        mesh.getSchema().set(AbcGeom.OPolyMeshSchemaSample(
            imath.V3fArrayFromBuffer(frame.points(g.scalp.vertices)), imath.IntArrayFromBuffer(faces.ravel()),
            imath.IntArrayFromBuffer(np.full(len(faces), 3, np.int32)), uvs))
    del top, archive  # the archive is written when the last reference goes
    tmp.replace(path)


def read_abc(path: str | Path) -> StrandSet:
    """Read every Curves object of an Alembic archive but guides (``groom_guide = 1``), in mm, +y up.

    Units and axes come from the ``hairbooth_frame`` property our files carry; other archives are taken as
    metres, Y-up (:data:`DEFAULT_FRAME`).
    """
    _, Abc, AbcGeom = _arrays()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    try:
        archive = Abc.IArchive(str(path))
        top = archive.getTop()
    except Exception as exc:  # the bindings raise bare RuntimeErrors for a damaged archive
        raise HairFormatError(path, f"not a readable Alembic archive ({exc})") from exc
    frame = DEFAULT_FRAME
    parts: list[StrandSet] = []

    def visit(obj: Any) -> None:
        nonlocal frame
        if AbcGeom.IXform.matches(obj.getHeader()):
            user = AbcGeom.IXform(obj, Abc.WrapExistingFlag.kWrapExisting).getSchema().getUserProperties()
            if user.valid() and user.getPropertyHeader("hairbooth_frame") is not None:
                frame = ExportFrame.parse(str(Abc.IStringProperty(user, "hairbooth_frame").getValue())) or frame
        if AbcGeom.ICurves.matches(obj.getHeader()):
            schema = AbcGeom.ICurves(obj, Abc.WrapExistingFlag.kWrapExisting).getSchema()
            arb = schema.getArbGeomParams()
            if arb.valid() and arb.getPropertyHeader("groom_guide") is not None:
                if int(AbcGeom.IInt16GeomParam(arb, "groom_guide").getExpandedValue().getVals()[0]) == 1:
                    return
            sample = schema.getValue()
            pts = np.array(sample.getPositions(), dtype=np.float64).reshape(-1, 3)
            counts = np.array(sample.getCurvesNumVertices(), dtype=np.int64)
            attrs = {}
            w = schema.getWidthsParam()
            if w.valid():
                widths = np.array(w.getExpandedValue().getVals(), dtype=np.float32)
                if len(widths) == len(pts):
                    attrs["thickness"] = widths / np.float32(frame.per_mm)
            if arb.valid() and arb.getPropertyHeader("groom_color") is not None:
                col = np.array(AbcGeom.IC3fGeomParam(arb, "groom_color").getExpandedValue().getVals(), dtype=np.float32)
                if col.shape == (len(pts), 3):
                    attrs["color"] = col
            try:
                parts.append(StrandSet.from_counts(frame.to_mm(pts), counts, **attrs))
            except StrandError as exc:
                raise HairFormatError(path, f"{obj.getFullName()}: {exc}") from exc
        for i in range(obj.getNumChildren()):
            visit(obj.getChild(i))

    visit(top)
    if not parts:
        raise HairFormatError(path, "the archive holds no curves")
    return StrandSet.concatenate(parts)
