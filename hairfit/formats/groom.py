"""A groom: strands bound to a scalp, as artists' tools take them.

:class:`Groom` adds to a :class:`~hairfit.strands.StrandSet` what a grooming or engine tool needs beside the
curves: the scalp mesh with its UVs, each strand's root on that scalp (position and UV), a colour per strand
and which strands are guides. :func:`bind_groom` builds one from strands and a scalp mesh. Everything is in
the project frame (mm, +y up, +z toward the face) until a writer maps it through an :class:`ExportFrame`
(units and up axis of the file).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from hairfit.errors import HairFormatError
from hairfit.head import closest_points, fit_sphere
from hairfit.mesh import TriangleMesh
from hairfit.strands import StrandSet

__all__ = ["DEFAULT_WIDTH_MM", "GUIDE_FRACTION", "UNITS", "UPS", "ExportFrame", "Groom", "bind_groom", "pick_guides",
           "scalp_uv", "strand_widths"]

#: root diameter, mm, of strands without a thickness (a typical scalp hair is 0.05–0.1 mm)
DEFAULT_WIDTH_MM = 0.07
#: diameter at the tip as a fraction of the root's, for strands without a thickness
TIP_WIDTH_FRACTION = 0.4
#: guides per strand when a writer picks them (Unreal's interpolation wants a few hundred guides per groom)
GUIDE_FRACTION = 0.01

UNITS = {"mm": 1.0, "cm": 0.1, "m": 0.001}  # file units per mm
UPS = ("y", "z")


@dataclass(frozen=True)
class ExportFrame:
    """Units and up axis of a written file.

    ``up="y"`` keeps the project frame (+y up, +z toward the face). ``up="z"`` rotates it to the Z-up frame
    of Blender and Unreal: ``(x, y, z) -> (x, -z, y)``, so the face looks along -y (Blender's front view).
    """

    units: str = "mm"
    up: str = "y"

    def __post_init__(self) -> None:
        if self.units not in UNITS:
            raise HairFormatError("--units", f"unknown units {self.units!r} (use {', '.join(UNITS)})")
        if self.up not in UPS:
            raise HairFormatError("--up", f"unknown up axis {self.up!r} (use y or z)")

    @property
    def per_mm(self) -> float:
        """File units per mm."""
        return UNITS[self.units]

    @property
    def meters_per_unit(self) -> float:
        return 0.001 / self.per_mm

    def points(self, p: np.ndarray) -> np.ndarray:
        """``(N, 3)`` mm project frame -> ``(N, 3)`` float32 in the file's units and axes."""
        q = np.asarray(p, dtype=np.float64).reshape(-1, 3) * self.per_mm
        if self.up == "z":
            q = np.stack([q[:, 0], -q[:, 2], q[:, 1]], axis=1)
        return np.ascontiguousarray(q, dtype=np.float32)

    def to_mm(self, q: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`points`: file coordinates -> ``(N, 3)`` float64 mm in the project frame."""
        p = np.asarray(q, dtype=np.float64).reshape(-1, 3) / self.per_mm
        if self.up == "z":
            p = np.stack([p[:, 0], p[:, 2], -p[:, 1]], axis=1)
        return p

    @property
    def is_project(self) -> bool:
        """True for the project frame itself (mm, +y up): no conversion."""
        return self.units == "mm" and self.up == "y"

    def strands(self, s: StrandSet) -> StrandSet:
        """``s`` (mm, project frame) in the file's units and axes; thickness scales with the units."""
        if self.is_project:
            return s
        thick = None if s.thickness is None else s.thickness * np.float32(self.per_mm)
        return StrandSet(self.points(s.points), s.offsets, thickness=thick, transparency=s.transparency, color=s.color)

    def strands_to_mm(self, s: StrandSet) -> StrandSet:
        """Inverse of :meth:`strands`."""
        if self.is_project:
            return s
        thick = None if s.thickness is None else s.thickness / np.float32(self.per_mm)
        return StrandSet(self.to_mm(s.points), s.offsets, thickness=thick, transparency=s.transparency, color=s.color)

    def describe(self) -> str:
        """``units=mm up=+y front=+z``: the tag the raw formats carry (``.hair`` info, PLY comment)."""
        return f"units={self.units} up=+{self.up} front={'+z' if self.up == 'y' else '-y'}"

    @classmethod
    def parse(cls, text: str) -> ExportFrame | None:
        """The frame a :meth:`describe` tag inside ``text`` names, or None when there is none."""
        m = re.search(r"units=(mm|cm|m)\b.*?up=\+([yz])\b", text)
        return cls(m.group(1), m.group(2)) if m else None


@dataclass(frozen=True, eq=False)
class Groom:
    """Strands with their scalp.

    ``strands``: ``N`` strands, mm, project frame, root first. ``scalp``: the mesh they grow from (mm) or
    None; ``scalp_uv`` ``(V, 2)`` float32 its per-vertex UVs in [0, 1]. ``root_uv`` ``(N, 2)`` float32 the UV
    of each root's closest scalp point, ``root_position`` ``(N, 3)`` float32 mm that point. ``strand_color``
    ``(N, 3)`` float32 linear RGB in [0, 1] or None. ``guides`` ``(G,)`` int64 indices of the strands that are
    guides (simulation and interpolation curves) or None.
    """

    strands: StrandSet
    scalp: TriangleMesh | None = None
    scalp_uv: np.ndarray | None = None
    root_uv: np.ndarray | None = None
    root_position: np.ndarray | None = None
    strand_color: np.ndarray | None = None
    guides: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = self.strands.n_strands
        for name, tail in (("root_uv", 2), ("root_position", 3), ("strand_color", 3)):
            a = getattr(self, name)
            if a is not None and np.asarray(a).shape != (n, tail):
                raise HairFormatError(name, f"{name} must have shape ({n}, {tail}), got {np.asarray(a).shape}")
        if self.scalp_uv is not None and (self.scalp is None or np.asarray(self.scalp_uv).shape != (len(self.scalp.vertices), 2)):
            raise HairFormatError("scalp_uv", "scalp_uv needs a scalp and one UV per scalp vertex")
        if self.guides is not None and np.asarray(self.guides).size and (
                np.min(self.guides) < 0 or np.max(self.guides) >= n):
            raise HairFormatError("guides", "guide indices out of range")

    def guide_strands(self) -> StrandSet | None:
        return None if self.guides is None else self.strands.select(np.asarray(self.guides, dtype=np.int64))

    def colors(self) -> np.ndarray | None:
        """``(N, 3)`` per-strand colour: ``strand_color``, else the mean of per-point colours, else None."""
        if self.strand_color is not None:
            return np.asarray(self.strand_color, dtype=np.float32)
        if self.strands.color is not None and self.strands.n_strands:
            c = np.add.reduceat(self.strands.color.astype(np.float64), self.strands.offsets[:-1], axis=0)
            return (c / self.strands.counts[:, None]).astype(np.float32)
        return None


def strand_widths(strands: StrandSet) -> np.ndarray:
    """``(P,)`` float32 diameters, mm: the strands' thickness, else :data:`DEFAULT_WIDTH_MM` at the root
    tapering linearly (by arc length) to :data:`TIP_WIDTH_FRACTION` of it at the tip."""
    if strands.thickness is not None:
        return strands.thickness.astype(np.float32)
    if not strands.n_points:
        return np.zeros(0, np.float32)
    s = strands.arclength()
    total = np.repeat(strands.lengths(), strands.counts)
    t = np.divide(s, total, out=np.zeros_like(s, dtype=np.float64), where=total > 0)
    return (DEFAULT_WIDTH_MM * (1.0 - (1.0 - TIP_WIDTH_FRACTION) * t)).astype(np.float32)


def scalp_uv(mesh: TriangleMesh) -> np.ndarray:
    """``(V, 2)`` float32 per-vertex UVs of a scalp or head mesh, in [0, 1].

    UVs the mesh carries (PLY vertex properties ``s t``, ``u v`` or ``texture_u texture_v``) are used as
    they are. Otherwise the mesh is unrolled by an azimuthal equal-area projection about the up axis through
    its least-squares sphere's centre: the crown maps to (0.5, 0.5), the face side toward v = 1, the left
    (+x) side toward u = 1; equal scalp areas get equal UV areas, so a texture painted on the UVs (density,
    length, colour) keeps its scale all over the scalp.
    """
    labels = mesh.vertex_labels
    for a, b in (("s", "t"), ("u", "v"), ("texture_u", "texture_v")):
        if a in labels and b in labels:
            return np.stack([labels[a], labels[b]], axis=1).astype(np.float32)
    v = mesh.vertices.astype(np.float64)
    if len(v) < 4:
        centre = v.mean(axis=0) - np.array([0.0, 1.0, 0.0])
    else:
        centre, _ = fit_sphere(v)
    d = v - centre
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    polar = np.arccos(np.clip(d[:, 1], -1.0, 1.0))
    r = np.sin(polar / 2.0)  # equal-area radius, 0 at the crown, 1 at the bottom pole
    r /= max(float(r.max()), 1e-12)
    horiz = np.maximum(np.hypot(d[:, 0], d[:, 2]), 1e-12)
    u = 0.5 + 0.5 * r * d[:, 0] / horiz
    w = 0.5 + 0.5 * r * d[:, 2] / horiz
    return np.stack([u, w], axis=1).astype(np.float32)


def pick_guides(strands: StrandSet, count: int) -> np.ndarray:
    """``(count,)`` int64 indices of strands whose roots spread evenly over the scalp (farthest-point
    sampling of the roots, starting from the strand nearest the roots' centroid)."""
    n = strands.n_strands
    count = min(max(int(count), 0), n)
    if count == 0:
        return np.zeros(0, np.int64)
    roots = strands.roots.astype(np.float64)
    picked = np.empty(count, np.int64)
    picked[0] = int(np.argmin(((roots - roots.mean(axis=0)) ** 2).sum(axis=1)))
    dist = ((roots - roots[picked[0]]) ** 2).sum(axis=1)
    for k in range(1, count):  # a loop over guides (hundreds), each step vectorized over strands
        picked[k] = int(np.argmax(dist))
        np.minimum(dist, ((roots - roots[picked[k]]) ** 2).sum(axis=1), out=dist)
    return np.sort(picked)


def bind_groom(strands: StrandSet, scalp: TriangleMesh | None = None, *, strand_color: np.ndarray | None = None,
               guides: np.ndarray | int | None = None) -> Groom:
    """A :class:`Groom` of ``strands`` (mm, project frame) rooted on ``scalp``.

    Each root is bound to its closest scalp point; its UV is the barycentric blend of the face's vertex UVs
    (:func:`scalp_uv`), so the curves' root UVs and the mesh's UV map agree. ``guides``: indices of guide
    strands, or how many to pick (:func:`pick_guides`); None picks :data:`GUIDE_FRACTION` of the strands.
    """
    if guides is None:
        guides = max(1, round(GUIDE_FRACTION * strands.n_strands)) if strands.n_strands else 0
    guide_index = pick_guides(strands, guides) if isinstance(guides, int) else np.asarray(guides, dtype=np.int64)
    if scalp is None or not strands.n_strands:
        return Groom(strands, scalp, scalp_uv(scalp) if scalp is not None else None, strand_color=strand_color,
                     guides=guide_index)
    uv = scalp_uv(scalp)
    q, face = closest_points(scalp, strands.roots)
    tri = scalp.vertices[scalp.faces[face]].astype(np.float64)  # (N, 3, 3)
    bary = _barycentric(q, tri)
    root_uv = (bary[:, :, None] * uv[scalp.faces[face]].astype(np.float64)).sum(axis=1)
    return Groom(strands, scalp, uv, root_uv.astype(np.float32), q.astype(np.float32), strand_color, guide_index)


def _barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """``(N, 3)`` barycentric coordinates of points ``p`` ``(N, 3)`` on triangles ``tri`` ``(N, 3, 3)``."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = np.where(np.abs(d00 * d11 - d01 * d01) > 1e-18, d00 * d11 - d01 * d01, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.clip(np.stack([1.0 - v - w, v, w], axis=1), 0.0, 1.0)
