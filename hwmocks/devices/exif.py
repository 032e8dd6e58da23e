"""Stamp a JPEG with the EXIF exposure time a DSLR writes: ``DateTimeOriginal`` + ``SubSecTimeOriginal``.

Written from the EXIF 2.32 / TIFF 6.0 layout (not from our reader, :mod:`rig.cameras.exif`): an APP1 segment
``"Exif\\0\\0"`` right after SOI, a little-endian TIFF header, IFD0 with the tags of the recorded JPEG's own
IFD0 whose values sit inline (``Orientation`` and the like; pointers and out-of-line values are dropped) plus
the Exif IFD pointer (0x8769), and the Exif IFD with 0x9003 (ASCII ``"YYYY:MM:DD HH:MM:SS\\0"``, 20 bytes) and
0x9291 (ASCII sub-second digits). Any Exif APP1 already in the JPEG is replaced: a replayed frame carries the
time of *this* exposure in the simulated body's clock, not the recorded one.
"""

from __future__ import annotations

import datetime as _dt
import struct

__all__ = ["stamp_exif"]

_ASCII = 2
_LONG = 4
_TYPE_SIZE = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 6: 1, 7: 1, 8: 2, 9: 4, 10: 8, 11: 4, 12: 8}
_POINTERS = (0x8769, 0x8825, 0xA005)  # Exif, GPS, Interop IFDs


def _split(jpeg: bytes) -> tuple[list[bytes], bytes]:
    """``(the marker segments before the scan, everything from SOS on)`` of a JPEG."""
    segs: list[bytes] = []
    i = 2
    while i + 4 <= len(jpeg) and jpeg[i] == 0xFF:
        marker = jpeg[i + 1]
        if marker == 0xDA:
            break
        (length,) = struct.unpack_from(">H", jpeg, i + 2)
        segs.append(jpeg[i : i + 2 + length])
        i += 2 + length
    return segs, jpeg[i:]


def _inline_ifd0(seg: bytes) -> list[tuple[int, int, int, bytes]]:
    """IFD0 entries of an Exif APP1 whose values are inline, as little-endian ``(tag, type, count, value4)``."""
    tiff = seg[10:]
    if len(tiff) < 8 or tiff[:2] not in (b"II", b"MM"):
        return []
    e = "<" if tiff[:2] == b"II" else ">"
    (off,) = struct.unpack_from(e + "I", tiff, 4)
    if off + 2 > len(tiff):
        return []
    (n,) = struct.unpack_from(e + "H", tiff, off)
    out = []
    for k in range(n):
        p = off + 2 + 12 * k
        if p + 12 > len(tiff):
            break
        tag, typ, count = struct.unpack_from(e + "HHI", tiff, p)
        size = _TYPE_SIZE.get(typ, 0) * count
        if tag in _POINTERS or not 0 < size <= 4 or typ not in (1, 2, 3, 4, 6, 7, 8, 9):
            continue
        raw = tiff[p + 8 : p + 8 + size]
        width = _TYPE_SIZE[typ]
        if e == ">" and width > 1:  # re-encode each value little-endian
            raw = b"".join(raw[j : j + width][::-1] for j in range(0, size, width))
        out.append((tag, typ, count, raw.ljust(4, b"\x00")))
    return out


def stamp_exif(jpeg: bytes, wall: _dt.datetime, subsec: str) -> bytes:
    """``jpeg`` with its exposure stamped ``wall`` (naive camera time, whole seconds) + ``subsec`` digits."""
    if not jpeg.startswith(b"\xff\xd8"):
        raise ValueError("not a JPEG (no SOI marker)")
    if not (subsec == "" or subsec.isdigit()):
        raise ValueError(f"sub-seconds must be decimal digits, got {subsec!r}")
    segs, rest = _split(jpeg)
    keep: list[bytes] = []
    ifd0: list[tuple[int, int, int, bytes]] = []
    for s in segs:
        if s[1] == 0xE1 and s[4:10] == b"Exif\x00\x00":
            ifd0 = _inline_ifd0(s)
        else:
            keep.append(s)
    stamp = wall.strftime("%Y:%m:%d %H:%M:%S").encode("ascii") + b"\x00"
    sub = subsec.encode("ascii") + b"\x00"
    n0 = len(ifd0) + 1
    exif_ifd_off = 8 + 2 + 12 * n0 + 4
    n1 = 2 if subsec else 1
    data_off = exif_ifd_off + 2 + 12 * n1 + 4
    entries0 = sorted([*ifd0, (0x8769, _LONG, 1, struct.pack("<I", exif_ifd_off))])
    out = bytearray(b"II" + struct.pack("<HI", 42, 8))
    out += struct.pack("<H", n0)
    for tag, typ, count, value in entries0:
        out += struct.pack("<HHI", tag, typ, count) + value
    out += struct.pack("<I", 0)
    out += struct.pack("<H", n1)
    out += struct.pack("<HHII", 0x9003, _ASCII, len(stamp), data_off)
    extra = stamp
    if subsec:
        if len(sub) <= 4:
            out += struct.pack("<HHI", 0x9291, _ASCII, len(sub)) + sub.ljust(4, b"\x00")
        else:
            out += struct.pack("<HHII", 0x9291, _ASCII, len(sub), data_off + len(stamp))
            extra += sub
    out += struct.pack("<I", 0)
    out += extra
    payload = b"Exif\x00\x00" + bytes(out)
    app1 = b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload
    return b"\xff\xd8" + app1 + b"".join(keep) + rest
