"""Image files: their size and their pixels, both as the sensor stored them.

The contract, for every reader of a shoot's images (recon, capture's verification, the studio): **pixels are
used as stored, EXIF orientation is never applied.** A DSLR mounted in portrait still writes its sensor's
landscape frame and adds an EXIF ``Orientation`` tag (6: "rotate 90° clockwise to display"); the rig calibration
is of that sensor frame (COLMAP reads images without applying the tag, and a fixed rig camera's intrinsics are
the sensor's), so a rotated image would no longer match its camera. OpenCV's ``imread``/``imdecode`` apply the
tag by default (``IMREAD_COLOR``, ``IMREAD_GRAYSCALE``, the reduced modes), while a JPEG's SOF header gives the
stored size — so the two would disagree on every portrait frame. Here they cannot:

- :func:`image_size` reads the stored ``(width, height)`` from the JPEG SOF or PNG IHDR header, no decoding;
- :func:`imread` / :func:`imdecode` decode with ``cv2.IMREAD_IGNORE_ORIENTATION`` added to the caller's flags,
  so a decoded array is ``(height, width[, channels])`` of exactly that size.

(``cv2.IMREAD_UNCHANGED`` already ignores the tag; adding the flag changes nothing there.)
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

__all__ = ["image_size", "imdecode", "imread"]

#: start-of-frame markers (baseline, extended, progressive, lossless; Huffman and arithmetic): they carry the size
_SOF_MARKERS = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})


def image_size(path: str | Path) -> tuple[int, int] | None:
    """Stored ``(width, height)`` px from a JPEG or PNG header without decoding, None if it is neither."""
    with open(path, "rb") as fh:
        head = fh.read(24)
        if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR":
            w, h = struct.unpack(">II", head[16:24])
            return int(w), int(h)
        if not head.startswith(b"\xff\xd8"):
            return None
        fh.seek(2)
        while True:
            b = fh.read(1)
            while b and b != b"\xff":
                b = fh.read(1)
            while b == b"\xff":
                b = fh.read(1)
            if not b:
                return None
            marker = b[0]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                continue
            raw = fh.read(2)
            if len(raw) < 2:
                return None
            (length,) = struct.unpack(">H", raw)
            if marker in _SOF_MARKERS:
                sof = fh.read(5)
                if len(sof) < 5:
                    return None
                h, w = struct.unpack(">HH", sof[1:5])
                return int(w), int(h)
            if marker == 0xD9:
                return None
            fh.seek(length - 2, 1)


def imread(path: str | Path, flags: int) -> np.ndarray | None:
    """``cv2.imread(path, flags)`` with the stored pixels (EXIF orientation not applied); None if unreadable."""
    import cv2

    img: np.ndarray | None = cv2.imread(str(path), flags | cv2.IMREAD_IGNORE_ORIENTATION)
    return img


def imdecode(data: bytes | np.ndarray, flags: int) -> np.ndarray | None:
    """``cv2.imdecode`` of encoded bytes with the stored pixels (EXIF orientation not applied); None if undecodable."""
    import cv2

    buf = np.frombuffer(data, np.uint8) if isinstance(data, bytes | bytearray) else data
    img: np.ndarray | None = cv2.imdecode(buf, flags | cv2.IMREAD_IGNORE_ORIENTATION)
    return img
