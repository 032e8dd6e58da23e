"""Test helpers: EXIF segments built by hand from the EXIF 2.3 / TIFF 6.0 layout — an ``Orientation`` tag, the way a
camera mounted on its side writes it, and a ``DateTimeOriginal`` + ``SubSecTimeOriginal`` exposure stamp.

The APP1 segment is built from the EXIF 2.3 / TIFF 6.0 layout: ``"Exif\\0\\0"``, an 8-byte TIFF header (byte order
``II`` or ``MM``, the magic 42, the offset 8 of IFD0), IFD0 with one entry — tag 0x0112 (Orientation), type 3
(SHORT), count 1, the value left-justified in the 4-byte value field — and a zero next-IFD offset.
"""

from __future__ import annotations

import struct

ORIENTATION_TAG = 0x0112
SHORT = 3


def exif_orientation_segment(orientation: int, *, byte_order: str = "II") -> bytes:
    """The whole APP1 segment (marker, length, payload) carrying ``Orientation = orientation``."""
    e = {"II": "<", "MM": ">"}[byte_order]
    tiff = byte_order.encode("ascii") + struct.pack(e + "HI", 42, 8)
    ifd0 = struct.pack(e + "H", 1) + struct.pack(e + "HHIH2x", ORIENTATION_TAG, SHORT, 1, orientation) + struct.pack(e + "I", 0)
    payload = b"Exif\x00\x00" + tiff + ifd0
    return b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload


def exif_datetime_segment(stamp: str, subsec: str | None, *, byte_order: str = "MM") -> bytes:
    """An APP1 segment whose IFD0 points (tag 0x8769) to an Exif IFD with 0x9003 = ``stamp`` ("YYYY:MM:DD HH:MM:SS")
    and, unless None, 0x9291 = ``subsec``; strings over 4 bytes stored out of line after the IFDs (as cameras do)."""
    e = {"II": "<", "MM": ">"}[byte_order]
    date = stamp.encode("ascii") + b"\x00"
    sub = None if subsec is None else subsec.encode("ascii") + b"\x00"
    n = 1 if sub is None else 2
    exif_off = 8 + 2 + 12 + 4
    data_off = exif_off + 2 + 12 * n + 4
    tiff = byte_order.encode("ascii") + struct.pack(e + "HI", 42, 8)
    tiff += struct.pack(e + "H", 1) + struct.pack(e + "HHII", 0x8769, 4, 1, exif_off) + struct.pack(e + "I", 0)
    tiff += struct.pack(e + "H", n) + struct.pack(e + "HHII", 0x9003, 2, len(date), data_off)
    tail = date
    if sub is not None and len(sub) <= 4:  # TIFF: a value of 4 bytes or less sits in the entry itself
        tiff += struct.pack(e + "HHI", 0x9291, 2, len(sub)) + sub.ljust(4, b"\x00")
    elif sub is not None:
        tiff += struct.pack(e + "HHII", 0x9291, 2, len(sub), data_off + len(date))
        tail += sub
    tiff += struct.pack(e + "I", 0) + tail
    payload = b"Exif\x00\x00" + tiff
    return b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload


def with_exif_orientation(jpeg: bytes, orientation: int, *, byte_order: str = "II") -> bytes:
    """``jpeg`` with an EXIF APP1 segment right after its SOI marker (where EXIF puts it)."""
    assert jpeg.startswith(b"\xff\xd8"), "not a JPEG"
    return jpeg[:2] + exif_orientation_segment(orientation, byte_order=byte_order) + jpeg[2:]


def restamped(recorded: bytes, delivered: bytes) -> bytes:
    """``recorded`` with the EXIF exposure stamp that ``delivered`` carries: what a replay camera should deliver
    for a recorded JPEG (its bytes unchanged but for the Exif APP1 segment)."""
    from hwmocks.devices.exif import stamp_exif
    from rig.cameras.exif import exif_time

    t = exif_time(delivered)
    assert t is not None, "the delivered frame has no EXIF exposure time"
    return stamp_exif(recorded, t.wall, t.subsec)
