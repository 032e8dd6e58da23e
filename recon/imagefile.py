"""Image files: their size and their pixels, both as the sensor stored them.

The contract, for every reader of a shoot's images (recon, capture's verification, the studio): **pixels are
used as stored, EXIF orientation is never applied.** A DSLR mounted in portrait still writes its sensor's
landscape frame and adds an EXIF ``Orientation`` tag (6: "rotate 90° clockwise to display"); the rig calibration
is of that sensor frame (COLMAP reads images without applying the tag, and a fixed rig camera's intrinsics are
the sensor's), so a rotated image would no longer match its camera. OpenCV's ``imread``/``imdecode`` apply the
tag by default (``IMREAD_COLOR``, ``IMREAD_GRAYSCALE``, the reduced modes), while a JPEG's SOF header gives the
stored size — so the two would disagree on every portrait frame. Here they cannot:

- :func:`image_size` reads the stored ``(width, height)`` from the JPEG SOF, PNG IHDR or TIFF IFD header, no decoding;
- :func:`imread` / :func:`imdecode` decode with ``cv2.IMREAD_IGNORE_ORIENTATION`` added to the caller's flags,
  so a decoded array is ``(height, width[, channels])`` of exactly that size.

(``cv2.IMREAD_UNCHANGED`` already ignores the tag; adding the flag changes nothing there.)

**Working resolution.** A rig calibration fixes the resolution recon works at; a camera may deliver its full
sensor frame, a whole multiple ``k`` of that (18 MP against a 864×1296 calibration: ``k = 4``).
:func:`working_scale` says which ``k`` a photo is (a one-line error when it is none), and :func:`imread` /
:func:`read_working` with ``size=`` hand recon the photo area-downscaled by ``k``: exactly the calibrated camera's
frame, so the calibration's intrinsics hold unchanged (equivalently: the full-size photo's intrinsics are the
calibration's focal lengths and principal point times ``k``).

**RAW.** :func:`develop_raw` develops a camera RAW (any format LibRaw reads: CR2, NEF, ARW, DNG, ...) with rawpy
to an 8-bit sRGB image, as stored (no rotation): the working image of a RAW-only rig.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["RAW_SUFFIXES", "WorkingSizeError", "develop_raw", "image_kind", "image_size", "imdecode", "imread",
           "working_scale"]

#: file suffixes of camera RAW formats (what :func:`develop_raw` is for)
RAW_SUFFIXES = (".cr2", ".cr3", ".crw", ".nef", ".arw", ".orf", ".rw2", ".raf", ".dng", ".pef")


class WorkingSizeError(ValueError):
    """A photo's size is neither its calibration's nor a whole multiple of it."""


def image_kind(data: bytes) -> str | None:
    """``"jpeg"``, ``"png"`` or ``"tiff"`` from a file's first bytes (None for anything else, RAW included)."""
    if data.startswith(b"\xff\xd8"):
        return "jpeg"
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return "tiff"
    return None


def _tiff_size(fh: Any, head: bytes) -> tuple[int, int] | None:
    """Width and length of the first IFD of a TIFF (tags 256/257, SHORT or LONG)."""
    end = "<" if head[:2] == b"II" else ">"
    (ifd,) = struct.unpack(end + "I", head[4:8])
    fh.seek(ifd)
    raw = fh.read(2)
    if len(raw) < 2:
        return None
    (n,) = struct.unpack(end + "H", raw)
    entries = fh.read(12 * n)
    found: dict[int, int] = {}
    for i in range(len(entries) // 12):
        tag, typ, _count = struct.unpack(end + "HHI", entries[12 * i:12 * i + 8])
        if tag in (256, 257):
            val = entries[12 * i + 8:12 * i + 12]
            found[tag] = struct.unpack(end + ("H" if typ == 3 else "I"), val[:2] if typ == 3 else val)[0]
    return (int(found[256]), int(found[257])) if 256 in found and 257 in found else None

#: start-of-frame markers (baseline, extended, progressive, lossless; Huffman and arithmetic): they carry the size
_SOF_MARKERS = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})


def image_size(path: str | Path) -> tuple[int, int] | None:
    """Stored ``(width, height)`` px from a JPEG, PNG or TIFF header without decoding, None if it is none of them."""
    with open(path, "rb") as fh:
        head = fh.read(24)
        if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR":
            w, h = struct.unpack(">II", head[16:24])
            return int(w), int(h)
        if image_kind(head) == "tiff":
            return _tiff_size(fh, head)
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


def imread(path: str | Path, flags: int, *, size: tuple[int, int] | None = None) -> np.ndarray | None:
    """``cv2.imread(path, flags)`` with the stored pixels (EXIF orientation not applied); None if unreadable.

    ``size``: the working ``(width, height)`` (the calibration's): a photo a whole multiple of it is
    area-downscaled to it; :class:`WorkingSizeError` if it is neither (module docstring)."""
    import cv2

    img: np.ndarray | None = cv2.imread(str(path), flags | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None or size is None:
        return img
    k = working_scale((img.shape[1], img.shape[0]), size, what=Path(path).name)
    if k == 1:
        return img
    out: np.ndarray = cv2.resize(img, (int(size[0]), int(size[1])), interpolation=cv2.INTER_AREA)
    return out


def working_scale(have: tuple[int, int], want: tuple[int, int], *, what: str = "image") -> int:
    """The whole ``k`` with ``have == k * want`` (``(width, height)`` px); :class:`WorkingSizeError` naming both
    sizes when there is none."""
    w, h = int(have[0]), int(have[1])
    cw, ch = int(want[0]), int(want[1])
    if cw > 0 and ch > 0 and w % cw == 0 and h % ch == 0 and w // cw == h // ch and w >= cw:
        return w // cw
    raise WorkingSizeError(f"{what} is {w}x{h} px: neither the calibration's {cw}x{ch} nor a whole multiple of it")


def develop_raw(data: bytes) -> np.ndarray:
    """A camera RAW file's bytes developed by LibRaw (rawpy) to ``(H, W, 3)`` uint8 BGR sRGB, as stored (no
    rotation): the camera's white balance, no auto brightening, the sRGB tone curve. ValueError if LibRaw cannot
    read it."""
    import io

    import rawpy

    try:
        with rawpy.imread(io.BytesIO(data)) as raw:
            rgb = raw.postprocess(use_camera_wb=True, no_auto_bright=True, output_bps=8, gamma=(2.4, 12.92),
                                  user_flip=0)
    except (rawpy.LibRawError, OSError) as exc:
        raise ValueError(f"RAW file does not develop: {exc}") from None
    return np.ascontiguousarray(rgb[..., ::-1])


def imdecode(data: bytes | np.ndarray, flags: int) -> np.ndarray | None:
    """``cv2.imdecode`` of encoded bytes with the stored pixels (EXIF orientation not applied); None if undecodable."""
    import cv2

    buf = np.frombuffer(data, np.uint8) if isinstance(data, bytes | bytearray) else data
    img: np.ndarray | None = cv2.imdecode(buf, flags | cv2.IMREAD_IGNORE_ORIENTATION)
    return img
