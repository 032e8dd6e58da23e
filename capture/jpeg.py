"""Frame inspection: is a downloaded frame a complete, well-formed, decodable JPEG (or PNG / TIFF)?

Verification (:mod:`capture.shot`, step ``verifying``) calls :func:`jpeg_problem` on every stored frame before it
becomes a shoot image: a frame cut short by a dropped USB transfer, or with a stretch of scrambled scan data, is
rejected with the reason instead of reaching the reconstruction. Machine-vision cameras deliver PNG (or TIFF):
:func:`image_problem` checks those by their own structure (a PNG must end with its IEND chunk) and a full decode.
"""

from __future__ import annotations

import numpy as np

from capture.errors import CaptureError
from recon.imagefile import RAW_SUFFIXES, develop_raw, image_kind, imdecode

__all__ = ["developed_jpeg", "image_problem", "is_raw_name", "jpeg_problem"]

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


def image_problem(data: bytes) -> str | None:
    """Why ``data`` is not a complete, decodable working image — a JPEG (:func:`jpeg_problem`), a PNG (ends with
    its IEND chunk) or a TIFF — None if it is one."""
    import cv2

    kind = image_kind(data)
    if kind == "jpeg":
        return jpeg_problem(data)
    if kind is None:
        return "not a JPEG, PNG or TIFF image"
    if kind == "png" and not data.endswith(b"IEND\xaeB`\x82"):
        return "truncated PNG (no IEND chunk at the end)"
    img = imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        return f"{kind.upper()} does not decode (corrupt)"
    return None


def is_raw_name(name: str) -> bool:
    """Whether a camera file name is a RAW (``IMG_0001.CR2``, ``.NEF``, ``.DNG``: :data:`recon.imagefile.RAW_SUFFIXES`)."""
    dot = name.rfind(".")
    return dot >= 0 and name[dot:].lower() in RAW_SUFFIXES


def developed_jpeg(raw: bytes, *, quality: int = 95) -> bytes:
    """The working JPEG of a RAW-only camera: its RAW developed by LibRaw (:func:`recon.imagefile.develop_raw`),
    encoded at ``quality``; CaptureError if it does not develop."""
    import cv2

    try:
        img = develop_raw(raw)
    except ValueError as exc:
        raise CaptureError(str(exc)) from None
    ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise CaptureError("the developed RAW could not be encoded as JPEG")
    return bytes(enc.tobytes())
