"""A decimated hairstyle for the pages' 3D viewer, as one compact binary (instead of the full ``.hair``).

``GET /web/shots/{id}/preview?strands=N&points=K`` (:mod:`ui.web.control`) serves, for a shoot folder, up to
``N`` strands (every strand, or an even thinning of them) each resampled to ``K`` points evenly by arc length,
each strand's captured colour (``hair/colour.npy``, :mod:`recon.colour`) and the fitted head mesh
(``hair/head.ply``, else the scalp ``hair/scalp.ply``). Little-endian layout, every section 4-byte aligned::

    offset  size          field
         0     4          magic "HBPV"
         4     4          u32 version (1)
         8     4          u32 strands S
        12     4          u32 points per strand K
        16     4          u32 flags: 1 colours present, 2 head mesh present
        20     4          u32 head vertices V
        24     4          u32 head triangles T
        28     4          u32 strands in the full hairstyle
        32   12 S K       f32 x y z per point, mm, project frame (+y up, +z toward the face), strand after strand
         .    4 ceil(3S/4) u8 sRGB r g b per strand (padded to 4 bytes)   [flag 1]
         .   12 V         f32 x y z per head vertex, mm                    [flag 2]
         .   12 T         u32 vertex indices per triangle                  [flag 2]

``ui/web/src/preview.js`` reads it. 8,000 strands of 16 points with a head are about 1.6 MB, a 40,000-strand
``.hair`` about 50 MB.
"""

from __future__ import annotations

import struct
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from hairfit.formats import read_strands
from hairfit.mesh import read_mesh

__all__ = ["DEFAULT_POINTS", "DEFAULT_STRANDS", "MAGIC", "PreviewCache", "build_preview"]

MAGIC = b"HBPV"
VERSION = 1
HEADER = struct.Struct("<4s7I")
DEFAULT_STRANDS = 8000
DEFAULT_POINTS = 16
MAX_STRANDS = 100_000
MAX_POINTS = 64
FLAG_COLOUR, FLAG_HEAD = 1, 2


def _srgb8(linear: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    s = np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


def build_preview(hair_path: Path, *, strands: int = DEFAULT_STRANDS, points: int = DEFAULT_POINTS,
                  colour_path: Path | None = None, head_path: Path | None = None) -> bytes:
    """The preview binary (module doc) of the hairstyle ``hair_path`` (any strand format), with the per-strand
    linear RGB of ``colour_path`` (``.npy``, ``(N, 3)``) and the mesh ``head_path`` where given and present."""
    hair = read_strands(hair_path)
    n_total = hair.n_strands
    keep = np.arange(n_total) if n_total <= strands else np.linspace(0, n_total - 1, strands).round().astype(np.int64)
    picked = hair.select(keep)
    pts = picked.resample(n=points).points.astype("<f4") if picked.n_strands else np.zeros((0, 3), "<f4")
    flags = 0
    body = [pts.tobytes()]
    if colour_path is not None and colour_path.is_file():
        rgb = np.load(colour_path, allow_pickle=False)
        if rgb.shape == (n_total, 3):
            flags |= FLAG_COLOUR
            c = _srgb8(rgb[keep]).tobytes()
            body.append(c + b"\0" * (-len(c) % 4))
    n_v = n_t = 0
    if head_path is not None and head_path.is_file():
        mesh = read_mesh(head_path)
        flags |= FLAG_HEAD
        n_v, n_t = len(mesh.vertices), len(mesh.faces)
        body += [mesh.vertices.astype("<f4").tobytes(), mesh.faces.astype("<u4").tobytes()]
    header = HEADER.pack(MAGIC, VERSION, picked.n_strands, points, flags, n_v, n_t, n_total)
    return header + b"".join(body)


class PreviewCache:
    """Built previews by (files, their sizes and mtimes, N, K): a shoot's preview is built once per request
    shape, not on every page load. Holds at most ``entries`` previews."""

    def __init__(self, entries: int = 8) -> None:
        self.entries = entries
        self._items: OrderedDict[tuple, bytes] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, folder: Path, hair_rel: str, *, strands: int, points: int) -> bytes:
        strands = max(1, min(int(strands), MAX_STRANDS))
        points = max(2, min(int(points), MAX_POINTS))
        hair = folder / hair_rel
        colour = hair.parent / "colour.npy"
        head = next((p for p in (hair.parent / "head.ply", hair.parent / "scalp.ply") if p.is_file()), None)
        stamp = tuple((str(p), p.stat().st_size, p.stat().st_mtime_ns) for p in (hair, colour, head)
                      if p is not None and p.is_file())
        key = (stamp, strands, points)
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        data = build_preview(hair, strands=strands, points=points, colour_path=colour, head_path=head)
        with self._lock:
            self._items[key] = data
            while len(self._items) > self.entries:
                self._items.popitem(last=False)
        return data
