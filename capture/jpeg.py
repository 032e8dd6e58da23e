"""JPEG inspection: is a downloaded frame a complete, well-formed, decodable JPEG?

Verification (:mod:`capture.shot`, step ``verifying``) calls :func:`jpeg_problem` on every stored frame before it
becomes a shoot image: a frame cut short by a dropped USB transfer, or with a stretch of scrambled scan data, is
rejected with the reason instead of reaching the reconstruction.
"""

from __future__ import annotations

import numpy as np

from recon.imagefile import imdecode

__all__ = ["jpeg_problem"]

#: markers that may follow a scan's entropy-coded data (restart markers are inside it; a progressive or
#: multi-scan JPEG continues with tables and another SOS; the last scan ends with EOI)
_AFTER_SCAN = frozenset({0xC4, 0xCC, 0xDA, 0xDB, 0xDD, 0xD9})


def jpeg_problem(data: bytes) -> str | None:
    """Why ``data`` is not a complete, well-formed, decodable JPEG (None if it is).

    Checked: SOI and EOI markers; the marker structure of every segment; inside entropy-coded data, every
    0xFF byte is stuffing (0xFF00), a fill byte, a restart marker or the marker that ends the scan — a
    scrambled stretch of scan data almost always breaks that (random bytes hold an 0xFF every 256 bytes,
    followed by an arbitrary byte); finally OpenCV must decode it (at 1/8 scale: cheap). Not detectable
    without a camera-side checksum: damage that keeps the byte syntax valid (a few flipped bits).
    """
    import cv2

    if not data.startswith(b"\xff\xd8"):
        return "not a JPEG (no SOI marker)"
    if not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
        return "truncated JPEG (no EOI marker)"
    buf = np.frombuffer(data, np.uint8)
    n = len(buf)
    i = 2
    while i < n:
        if buf[i] != 0xFF:
            return f"corrupt JPEG (no marker at byte {i})"
        while i < n and buf[i] == 0xFF:
            i += 1
        if i >= n:
            return "truncated JPEG (marker at the end)"
        marker = int(buf[i])
        i += 1
        if marker == 0xD9:
            return None if (n - i) <= 0 or not buf[i:].any() else "corrupt JPEG (data after EOI)"
        if 0xD0 <= marker <= 0xD7 or marker == 0x01:
            continue
        if i + 2 > n:
            return "truncated JPEG (segment header)"
        length = int(buf[i]) << 8 | int(buf[i + 1])
        if length < 2 or i + length > n:
            return f"corrupt JPEG (segment 0xFF{marker:02X} at byte {i - 2} has length {length})"
        i += length
        if marker != 0xDA:
            continue
        # entropy-coded data until the next marker that is not stuffing / fill / restart (vectorised scan)
        ff = np.flatnonzero(buf[i : n - 1] == 0xFF) + i
        nxt = buf[ff + 1]
        ends = ff[(nxt != 0x00) & (nxt != 0xFF) & ((nxt < 0xD0) | (nxt > 0xD7))]
        if ends.size == 0:
            return "truncated JPEG (scan data runs to the end)"
        j = int(ends[0])
        if int(buf[j + 1]) not in _AFTER_SCAN:
            return f"corrupt JPEG (scan data broken at byte {j}: 0xFF{int(buf[j + 1]):02X})"
        i = j
    img = imdecode(buf, cv2.IMREAD_REDUCED_GRAYSCALE_8)
    if img is None or img.size == 0:
        return "JPEG does not decode (corrupt)"
    return None
