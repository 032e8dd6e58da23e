"""Test helper: put an EXIF ``Orientation`` tag into a JPEG, the way a camera mounted on its side writes it.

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


def with_exif_orientation(jpeg: bytes, orientation: int, *, byte_order: str = "II") -> bytes:
    """``jpeg`` with an EXIF APP1 segment right after its SOI marker (where EXIF puts it)."""
    assert jpeg.startswith(b"\xff\xd8"), "not a JPEG"
    return jpeg[:2] + exif_orientation_segment(orientation, byte_order=byte_order) + jpeg[2:]
