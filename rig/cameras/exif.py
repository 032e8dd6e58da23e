"""When a DSLR says it exposed a frame: EXIF ``DateTimeOriginal`` + ``SubSecTimeOriginal`` of its JPEG.

Layout read (EXIF 2.32 / TIFF 6.0): the JPEG's APP1 segment ``"Exif\\0\\0"`` holds a TIFF header (``II`` or
``MM``, 42, offset of IFD0); IFD0's tag 0x8769 points to the Exif IFD, whose tag 0x9003 (ASCII, 20 bytes) is
``"YYYY:MM:DD HH:MM:SS"`` and tag 0x9291 (ASCII) the fraction of that second as decimal digits (DSLRs write
two: 10 ms steps). Only the segments before the scan (SOS) are looked at; anything malformed reads as "no
exposure time", never as an error: a frame without a readable EXIF time is simply not ``exif``-synced.

The wall time has no time zone (``OffsetTimeOriginal`` follows the body's own zone setting, which a booth
does not maintain), so it is read as *host local time*, the same way libgphoto2 reads and writes a PTP
``DateTime`` (``mktime``/``localtime``): a camera whose clock was set from this host, and whose offset was
read back through the same widget (:meth:`rig.cameras.base.Camera.sync_clock`), is then compared in one
convention.
"""

from __future__ import annotations

import datetime as _dt
import re
import struct
from dataclasses import dataclass

__all__ = ["ExifTime", "exif_time", "wall_to_epoch"]

_TAG_EXIF_IFD = 0x8769
_TAG_DATETIME_ORIGINAL = 0x9003
_TAG_SUBSEC_ORIGINAL = 0x9291
_ASCII = 2
_LONG = 4
_DATETIME_RE = re.compile(r"^(\d{4}):(\d{2}):(\d{2}) (\d{2}):(\d{2}):(\d{2})$")


@dataclass(frozen=True)
class ExifTime:
    """An exposure time as the camera stamped it: its wall time (naive) and the sub-second digits."""

    wall: _dt.datetime
    subsec: str = ""

    @property
    def resolution_s(self) -> float:
        """The step of the stamp: 1 s without sub-seconds, else one unit of the last digit (0.01 s for two)."""
        return 10.0 ** -len(self.subsec) if self.subsec else 1.0

    @property
    def epoch(self) -> float:
        """The stamp as epoch seconds, the wall time read as host local time (module docstring)."""
        frac = int(self.subsec) / 10 ** len(self.subsec) if self.subsec else 0.0
        return wall_to_epoch(self.wall) + frac

    @property
    def text(self) -> str:
        """``"2026-12-18 13:53:10.25"``: the stamp as the camera wrote it (its clock, no zone)."""
        return f"{self.wall:%Y-%m-%d %H:%M:%S}" + (f".{self.subsec}" if self.subsec else "")

    def to_json(self) -> dict[str, str]:
        return {"datetime_original": self.wall.strftime("%Y:%m:%d %H:%M:%S"), "subsec_time_original": self.subsec}


def wall_to_epoch(wall: _dt.datetime) -> float:
    """A naive camera wall time as epoch seconds, read as host local time (as libgphoto2 reads a PTP DateTime)."""
    return wall.timestamp()


def _segments(data: bytes) -> list[bytes]:
    """The APP1 payloads before the scan."""
    out: list[bytes] = []
    if not data.startswith(b"\xff\xd8"):
        return out
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return out
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD9, 0xDA):  # EOI, SOS: no metadata after this
            return out
        if 0xD0 <= marker <= 0xD7 or marker == 0x01:
            i += 2
            continue
        (length,) = struct.unpack_from(">H", data, i + 2)
        if length < 2 or i + 2 + length > len(data):
            return out
        if marker == 0xE1:
            out.append(data[i + 4 : i + 2 + length])
        i += 2 + length
    return out


def _ifd(tiff: bytes, offset: int, e: str) -> dict[int, tuple[int, int, bytes]]:
    """``{tag: (type, count, the 4-byte value field)}`` of the IFD at ``offset`` (empty if out of bounds)."""
    if offset < 8 or offset + 2 > len(tiff):
        return {}
    (n,) = struct.unpack_from(e + "H", tiff, offset)
    if offset + 2 + 12 * n > len(tiff):
        return {}
    out = {}
    for k in range(n):
        tag, typ, count = struct.unpack_from(e + "HHI", tiff, offset + 2 + 12 * k)
        out[tag] = (typ, count, tiff[offset + 2 + 12 * k + 8 : offset + 2 + 12 * k + 12])
    return out


def _ascii(tiff: bytes, entry: tuple[int, int, bytes] | None, e: str) -> str | None:
    if entry is None or entry[0] != _ASCII:
        return None
    _, count, field = entry
    if count <= 4:
        raw = field[:count]
    else:
        (off,) = struct.unpack(e + "I", field)
        if off + count > len(tiff):
            return None
        raw = tiff[off : off + count]
    return raw.split(b"\x00", 1)[0].decode("ascii", "replace").strip()


def exif_time(data: bytes) -> ExifTime | None:
    """The EXIF exposure time of a JPEG's bytes, None when it has none (or it cannot be read)."""
    for seg in _segments(data):
        if not seg.startswith(b"Exif\x00\x00") or len(seg) < 14:
            continue
        tiff = seg[6:]
        order = tiff[:2]
        if order not in (b"II", b"MM"):
            continue
        e = "<" if order == b"II" else ">"
        magic, ifd0_off = struct.unpack_from(e + "HI", tiff, 2)
        if magic != 42:
            continue
        ptr = _ifd(tiff, ifd0_off, e).get(_TAG_EXIF_IFD)
        if ptr is None or ptr[0] != _LONG:
            continue
        exif = _ifd(tiff, struct.unpack(e + "I", ptr[2])[0], e)
        text = _ascii(tiff, exif.get(_TAG_DATETIME_ORIGINAL), e)
        m = _DATETIME_RE.match(text or "")
        if not m:
            continue
        try:
            year, month, day, hour, minute, second = (int(g) for g in m.groups())
            wall = _dt.datetime(year, month, day, hour, minute, second)
        except ValueError:
            continue
        subsec = _ascii(tiff, exif.get(_TAG_SUBSEC_ORIGINAL), e) or ""
        return ExifTime(wall, subsec if subsec.isdigit() and len(subsec) <= 9 else "")
    return None
