"""Cem Yuksel's ``.hair`` format (http://www.cemyuksel.com/research/hairmodels/).

Little-endian. A 128-byte header::

    offset size  field
         0    4  signature "HAIR"
         4    4  u32 number of strands
         8    4  u32 total number of points
        12    4  u32 array flags: 1 segments, 2 points, 4 thickness, 8 transparency, 16 colours
        16    4  u32 default segment count (used when there is no segments array)
        20    4  f32 default thickness
        24    4  f32 default transparency
        28   12  f32 x3 default colour
        40   88  info text (NUL padded)

then the arrays in flag order: segments u16 per strand, points f32x3, thickness f32, transparency
f32, colours f32x3 per point. A strand of ``n`` segments has ``n + 1`` points, so no strand may have
more than 65,535 segments.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from hairfit.errors import HairFormatError, StrandError
from hairfit.formats.groom import ExportFrame
from hairfit.strands import StrandSet

__all__ = ["HEADER", "read_hair", "write_hair"]

HEADER = struct.Struct("<4sIIIIff3f88s")
assert HEADER.size == 128

FLAG_SEGMENTS, FLAG_POINTS, FLAG_THICKNESS, FLAG_TRANSPARENCY, FLAG_COLOR = 1, 2, 4, 8, 16
MAX_SEGMENTS = 65535


def write_hair(path: str | Path, strands: StrandSet, *, frame: ExportFrame | None = None, info: str | None = None,
               default_thickness: float = 0.07, default_transparency: float = 0.0,
               default_color: tuple[float, float, float] = (0.3, 0.2, 0.1)) -> None:
    """Write ``strands`` (mm, project frame) as ``.hair`` in ``frame``'s units and axes (default mm, +y up).

    The info text is ``info`` when given, else ``hairbooth units=mm up=+y front=+z`` (the frame), which
    :func:`read_hair` honours. The segments array is omitted when all strands share a count.
    """
    path = Path(path)
    frame = frame or ExportFrame()
    if info is None:
        info = f"hairbooth {frame.describe()}"
    strands = frame.strands(strands)
    segs = strands.counts - 1
    if strands.n_strands and segs.max() > MAX_SEGMENTS:
        bad = int(np.argmax(segs))
        raise HairFormatError(path, f"strand {bad} has {int(segs[bad])} segments; .hair allows at most {MAX_SEGMENTS}")
    uniform = strands.n_strands > 0 and bool((segs == segs[0]).all())
    flags = FLAG_POINTS
    if not uniform:
        flags |= FLAG_SEGMENTS
    flags |= FLAG_THICKNESS if strands.thickness is not None else 0
    flags |= FLAG_TRANSPARENCY if strands.transparency is not None else 0
    flags |= FLAG_COLOR if strands.color is not None else 0
    info_bytes = info.encode("utf-8")[:87]
    header = HEADER.pack(b"HAIR", strands.n_strands, strands.n_points, flags, int(segs[0]) if uniform else 0,
                         default_thickness, default_transparency, *default_color, info_bytes)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(header)
        if flags & FLAG_SEGMENTS:
            fh.write(segs.astype("<u2").tobytes())
        fh.write(strands.points.astype("<f4").tobytes())
        for arr in (strands.thickness, strands.transparency, strands.color):
            if arr is not None:
                fh.write(arr.astype("<f4").tobytes())
    tmp.replace(path)


def read_hair(path: str | Path) -> StrandSet:
    """Read a ``.hair`` file, honouring the defaults and every optional array.

    Without a segments array every strand has the default segment count. Without a thickness or
    transparency array a non-zero default fills that attribute for every point. The default colour is
    not expanded into a per-point array (it would be a constant); files that need colour carry the array.
    An info text naming other units or axes (as :func:`write_hair` writes it) is converted to mm, +y up.
    """
    path = Path(path)
    data = path.read_bytes()
    if len(data) < HEADER.size:
        raise HairFormatError(path, f"truncated: {len(data)} bytes, the .hair header alone is {HEADER.size}")
    sig, n_strands, n_points, flags, d_seg, d_thick, d_transp, *_colour, info = HEADER.unpack_from(data)
    if sig != b"HAIR":
        raise HairFormatError(path, f"wrong signature {sig!r} (a .hair file starts with b'HAIR')")
    if flags & ~0x1F:
        raise HairFormatError(path, f"unknown array flags 0x{flags:x}")
    if not flags & FLAG_POINTS:
        raise HairFormatError(path, "the file has no points array (flag 2 unset)")
    pos = HEADER.size

    def take(dtype: str, count: int, what: str) -> np.ndarray:
        nonlocal pos
        need = np.dtype(dtype).itemsize * count
        if pos + need > len(data):
            raise HairFormatError(path, f"truncated in the {what} array: needs {need} bytes, {len(data) - pos} left")
        arr = np.frombuffer(data, dtype=dtype, count=count, offset=pos)
        pos += need
        return arr

    if flags & FLAG_SEGMENTS:
        segs = take("<u2", n_strands, "segments").astype(np.int64)
    else:
        segs = np.full(n_strands, d_seg, dtype=np.int64)
    counts = segs + 1
    if int(counts.sum()) != n_points:
        raise HairFormatError(path, f"counts do not add up: segments give {int(counts.sum())} points, header says {n_points}")
    points = take("<f4", 3 * n_points, "points").reshape(n_points, 3)
    attrs: dict[str, np.ndarray] = {}
    if flags & FLAG_THICKNESS:
        attrs["thickness"] = take("<f4", n_points, "thickness")
    elif d_thick != 0:
        attrs["thickness"] = np.full(n_points, d_thick, np.float32)
    if flags & FLAG_TRANSPARENCY:
        attrs["transparency"] = take("<f4", n_points, "transparency")
    elif d_transp != 0:
        attrs["transparency"] = np.full(n_points, d_transp, np.float32)
    if flags & FLAG_COLOR:
        attrs["color"] = take("<f4", 3 * n_points, "colour").reshape(n_points, 3)
    if pos != len(data):
        raise HairFormatError(path, f"{len(data) - pos} unexpected bytes after the last array (counts do not add up)")
    frame = ExportFrame.parse(info.split(b"\0", 1)[0].decode("utf-8", "replace")) or ExportFrame()
    try:
        return frame.strands_to_mm(StrandSet.from_counts(points, counts, **attrs))
    except StrandError as exc:
        raise HairFormatError(path, str(exc)) from exc
