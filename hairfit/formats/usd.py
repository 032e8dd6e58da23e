"""Strands as a USD groom through ``usd-core``.

Layout (``/Groom`` is the default prim, ``kind = component``)::

    /Groom           Xform
    /Groom/Strands   BasisCurves, linear, non-periodic: every strand
    /Groom/Guides    BasisCurves, purpose "guide": the guide strands (copies of some of /Groom/Strands)
    /Groom/Scalp     Mesh: the scalp the strands grow from, with its ``st`` UVs (vertex)

The curves carry per-vertex ``widths`` (diameters, root to tip: the strands' thickness or a taper from
0.07 mm) and per-strand (``uniform``) primvars: ``st`` (float2, the root's UV on the scalp), ``rootPosition``
(point3f, the root's closest scalp point), ``strandId`` (int, the strand's index) and ``displayColor`` (the
strand's colour; per vertex when the strands carry per-point colour). Guides also carry ``hairbooth:guide = 1``.
``extent`` is authored on every geometric prim. Units and up axis follow the :class:`ExportFrame`: by default
Y-up with ``metersPerUnit = 0.001`` (millimetres), so Houdini, Blender, Unreal and Omniverse place the hair at
its true size. ``.usda`` is text, ``.usdc`` and ``.usd`` are the binary crate format.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hairfit.errors import HairFormatError, StrandError
from hairfit.formats.groom import ExportFrame, Groom, strand_widths
from hairfit.strands import StrandSet

__all__ = ["GUIDES_PATH", "PRIM_PATH", "SCALP_PATH", "read_usd", "write_usd"]

ROOT_PATH = "/Groom"
PRIM_PATH = "/Groom/Strands"
GUIDES_PATH = "/Groom/Guides"
SCALP_PATH = "/Groom/Scalp"


def _extent(points: np.ndarray, pad: float = 0.0) -> np.ndarray:
    return np.stack([points.min(axis=0) - pad, points.max(axis=0) + pad]).astype(np.float32)


def _define_curves(stage: Any, path: str, strands: StrandSet, frame: ExportFrame, *, root_uv: np.ndarray | None,
                   root_position: np.ndarray | None, ids: np.ndarray, color: np.ndarray | None) -> Any:
    from pxr import Sdf, UsdGeom, Vt

    curves = UsdGeom.BasisCurves.Define(stage, path)
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
    pts = frame.points(strands.points)
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(strands.counts.astype(np.int32)))
    widths = strand_widths(strands) * np.float32(frame.per_mm)
    curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(widths))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    pv = UsdGeom.PrimvarsAPI(curves)
    uniform = UsdGeom.Tokens.uniform
    if root_uv is not None:
        pv.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, uniform).Set(Vt.Vec2fArray.FromNumpy(root_uv))
    if root_position is not None:
        pv.CreatePrimvar("rootPosition", Sdf.ValueTypeNames.Point3fArray, uniform).Set(
            Vt.Vec3fArray.FromNumpy(frame.points(root_position)))
    pv.CreatePrimvar("strandId", Sdf.ValueTypeNames.IntArray, uniform).Set(Vt.IntArray.FromNumpy(ids.astype(np.int32)))
    if strands.color is not None:
        pv.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex).Set(
            Vt.Vec3fArray.FromNumpy(strands.color))
    elif color is not None:
        pv.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, uniform).Set(
            Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(color, dtype=np.float32)))
    if strands.n_points:
        curves.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(_extent(pts, float(widths.max()) / 2)))
    return curves


def write_usd(path: str | Path, groom: Groom | StrandSet, frame: ExportFrame | None = None) -> None:
    """Write ``groom`` (or bare strands) as a USD groom (see the module doc), atomically."""
    from pxr import Kind, Sdf, Usd, UsdGeom, Vt

    g = groom if isinstance(groom, Groom) else Groom(groom)
    frame = frame or ExportFrame()
    path = Path(path)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    if tmp.exists():
        tmp.unlink()
    fmt = "usdc" if path.suffix.lower() == ".usd" else None
    layer = Sdf.Layer.CreateNew(str(tmp), args={"format": fmt} if fmt else {})
    if layer is None:
        raise HairFormatError(path, "usd-core could not create the layer")
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if frame.up == "y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, frame.meters_per_unit)
    root = UsdGeom.Xform.Define(stage, ROOT_PATH)
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)
    strands = g.strands
    colors = g.colors()
    _define_curves(stage, PRIM_PATH, strands, frame, root_uv=g.root_uv, root_position=g.root_position,
                   ids=np.arange(strands.n_strands), color=colors)
    if g.guides is not None and len(g.guides):
        gi = np.asarray(g.guides, dtype=np.int64)
        guides = _define_curves(stage, GUIDES_PATH, strands.select(gi), frame,
                                root_uv=None if g.root_uv is None else g.root_uv[gi],
                                root_position=None if g.root_position is None else g.root_position[gi],
                                ids=gi, color=None if colors is None else colors[gi])
        guides.CreatePurposeAttr(UsdGeom.Tokens.guide)
        guides.GetPrim().CreateAttribute("hairbooth:guide", Sdf.ValueTypeNames.Int, custom=True).Set(1)
    if g.scalp is not None and len(g.scalp.faces):
        mesh = UsdGeom.Mesh.Define(stage, SCALP_PATH)
        mp = frame.points(g.scalp.vertices)
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(mp))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(g.scalp.faces), 3, np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(g.scalp.faces.astype(np.int32).ravel()))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(_extent(mp)))
        if g.scalp_uv is not None:
            UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
                Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(g.scalp_uv, dtype=np.float32)))
    layer.Save()
    del stage, layer
    tmp.replace(path)


def read_usd(path: str | Path) -> StrandSet:
    """Read every ``BasisCurves`` prim of the stage but guides (concatenated), converted to mm, +y up."""
    from pxr import Tf, Usd, UsdGeom

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as exc:
        raise HairFormatError(path, "not a readable USD file") from exc
    if stage is None:
        raise HairFormatError(path, "not a readable USD file")
    up = "z" if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z else "y"
    frame = ExportFrame("mm", up)
    to_mm = UsdGeom.GetStageMetersPerUnit(stage) * 1000.0
    parts: list[StrandSet] = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.BasisCurves):
            continue
        c = UsdGeom.BasisCurves(prim)
        if c.GetPurposeAttr().Get() == UsdGeom.Tokens.guide:
            continue
        pts = frame.to_mm(np.asarray(c.GetPointsAttr().Get() or [], dtype=np.float64).reshape(-1, 3) * to_mm)
        counts = np.asarray(c.GetCurveVertexCountsAttr().Get() or [], dtype=np.int64)
        if counts.sum() != len(pts):
            raise HairFormatError(path, f"{prim.GetPath()}: curveVertexCounts add up to {counts.sum()}, points are {len(pts)}")
        attrs = {}
        widths = c.GetWidthsAttr().Get()
        if widths is not None and len(widths) == len(pts):
            attrs["thickness"] = np.asarray(widths, dtype=np.float32) * to_mm
        pv = UsdGeom.PrimvarsAPI(c).GetPrimvar("displayColor")
        if pv and pv.HasValue():
            col = np.asarray(pv.Get(), dtype=np.float32).reshape(-1, 3)
            if len(col) == len(pts):
                attrs["color"] = col
        try:
            parts.append(StrandSet.from_counts(pts, counts, **attrs))
        except StrandError as exc:
            raise HairFormatError(path, f"{prim.GetPath()}: {exc}") from exc
    if not parts:
        raise HairFormatError(path, "the stage holds no BasisCurves prim")
    return StrandSet.concatenate(parts)
