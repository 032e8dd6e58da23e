"""Strands as USD ``BasisCurves`` (linear, non-periodic) through ``usd-core``.

The stage is Y-up with ``metersPerUnit = 0.001`` (millimetres), so Houdini, Blender, Unreal and
Omniverse place the hair at its true size. ``widths`` are per-vertex diameters in mm (thickness or a
default 0.07 mm); ``primvars:displayColor`` carries colour when the strands have it. ``.usda`` is text,
``.usdc`` and ``.usd`` are the binary crate format.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hairfit.errors import HairFormatError, StrandError
from hairfit.strands import StrandSet

__all__ = ["read_usd", "write_usd"]

DEFAULT_WIDTH_MM = 0.07
PRIM_PATH = "/Hair/Strands"


def write_usd(path: str | Path, strands: StrandSet) -> None:
    from pxr import Sdf, Usd, UsdGeom, Vt

    path = Path(path)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    if tmp.exists():
        tmp.unlink()
    fmt = "usdc" if path.suffix.lower() == ".usd" else None
    layer = Sdf.Layer.CreateNew(str(tmp), args={"format": fmt} if fmt else {})
    if layer is None:
        raise HairFormatError(path, "usd-core could not create the layer")
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.001)
    root = UsdGeom.Xform.Define(stage, "/Hair")
    stage.SetDefaultPrim(root.GetPrim())
    curves = UsdGeom.BasisCurves.Define(stage, PRIM_PATH)
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(strands.points))
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(strands.counts.astype(np.int32)))
    widths = strands.thickness if strands.thickness is not None else np.full(strands.n_points, DEFAULT_WIDTH_MM, np.float32)
    curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(widths))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    if strands.color is not None:
        pv = UsdGeom.PrimvarsAPI(curves).CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex)
        pv.Set(Vt.Vec3fArray.FromNumpy(strands.color))
    if strands.n_points:
        lo, hi = strands.bounds()
        curves.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    layer.Save()
    del stage, layer
    tmp.replace(path)


def read_usd(path: str | Path) -> StrandSet:
    """Read every ``BasisCurves`` prim of the stage (concatenated), in the stage's units converted to mm."""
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
    to_mm = UsdGeom.GetStageMetersPerUnit(stage) * 1000.0
    parts: list[StrandSet] = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.BasisCurves):
            continue
        c = UsdGeom.BasisCurves(prim)
        pts = np.asarray(c.GetPointsAttr().Get() or [], dtype=np.float64).reshape(-1, 3) * to_mm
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
