"""Strands as PLY polylines for viewers: a ``vertex`` element (``x y z``, optional ``thickness`` and
``red green blue`` as floats) and an ``edge`` element (``vertex1 vertex2``) joining consecutive points of
each strand. Reading accepts edge lists whose edges join consecutive vertices (in either direction),
which is how polyline exporters write them; a vertex with no edge is a one-point strand.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hairfit.errors import HairFormatError, StrandError
from hairfit.formats.groom import ExportFrame
from hairfit.ply import PlyElement, read_ply, write_ply
from hairfit.strands import StrandSet

__all__ = ["read_ply_strands", "write_ply_strands"]


def write_ply_strands(path: str | Path, strands: StrandSet, *, frame: ExportFrame | None = None, binary: bool = True) -> None:
    """Write ``strands`` (mm, project frame) in ``frame``'s units and axes, named in a header comment."""
    frame = frame or ExportFrame()
    strands = frame.strands(strands)
    p = strands.points
    props = {"x": p[:, 0], "y": p[:, 1], "z": p[:, 2]}
    if strands.thickness is not None:
        props["thickness"] = strands.thickness
    if strands.color is not None:
        props.update(red=strands.color[:, 0], green=strands.color[:, 1], blue=strands.color[:, 2])
    start = np.arange(strands.n_points - 1, dtype=np.int64)[strands._segment_mask()] if strands.n_points else np.zeros(0, int)
    edges = {"vertex1": start.astype(np.int32), "vertex2": (start + 1).astype(np.int32)}
    write_ply(path, [PlyElement("vertex", props), PlyElement("edge", edges)], binary=binary,
              comments=[f"hairbooth strands as polylines, {frame.describe()}"])


def read_ply_strands(path: str | Path) -> StrandSet:
    """Read PLY polylines; a comment naming units and axes (as :func:`write_ply_strands` writes) converts to mm, +y up."""
    path = Path(path)
    el, comments = read_ply(path)
    frame = next((f for f in map(ExportFrame.parse, comments) if f is not None), ExportFrame())
    vert = el.get("vertex")
    if vert is None or not all(k in vert for k in "xyz"):
        raise HairFormatError(path, "PLY polylines need a 'vertex' element with x y z")
    pts = np.stack([vert["x"], vert["y"], vert["z"]], axis=1)
    n = pts.shape[0]
    edge = el.get("edge")
    if edge is None or "vertex1" not in edge or "vertex2" not in edge:
        raise HairFormatError(path, "PLY polylines need an 'edge' element with vertex1 vertex2 (is this a point cloud?)")
    a = np.minimum(edge["vertex1"], edge["vertex2"]).astype(np.int64)
    b = np.maximum(edge["vertex1"], edge["vertex2"]).astype(np.int64)
    if a.size and (a.min() < 0 or b.max() >= n):
        raise HairFormatError(path, "an edge indexes a vertex that does not exist")
    if ((b - a) != 1).any():
        raise HairFormatError(path, "edges must join consecutive vertices (polylines stored strand after strand)")
    linked = np.zeros(max(n - 1, 0), dtype=bool)
    linked[a] = True
    breaks = np.flatnonzero(~linked) + 1
    offsets = np.concatenate([[0], breaks, [n]]).astype(np.int64) if n else np.zeros(1, np.int64)
    attrs = {}
    if "thickness" in vert:
        attrs["thickness"] = vert["thickness"]
    if all(k in vert for k in ("red", "green", "blue")):
        rgb = np.stack([vert["red"], vert["green"], vert["blue"]], axis=1).astype(np.float32)
        if vert["red"].dtype.kind in "ui":
            rgb /= 255.0
        attrs["color"] = rgb
    try:
        return frame.strands_to_mm(StrandSet(pts, offsets, **attrs))
    except StrandError as exc:
        raise HairFormatError(path, str(exc)) from exc
