"""What a replay body writes to its card at full size: an 18 MP-class JPEG and, when asked, a RAW file.

A recorded shoot holds working-resolution JPEGs (864×1296 in the synthetic studio); a DSLR writes its sensor's
full frame, a whole multiple of that (×4: 3456×5184, 18 MP) — 6–9 MB of JPEG, plus a RAW. So that transfers
and storage take what they take on a booth, :func:`full_size_jpeg` upsamples a recorded frame by a whole
``scale`` and adds a sensor-like grain (±``grain`` levels, a seeded tile shifted per body: cheap to make and
incompressible, as real sensor noise is) before encoding it; downscaled by the same ``scale`` it is the
recorded frame again up to the grain (:func:`recon.imagefile.read_working` does that for recon).

:func:`dng_from_bgr` writes the RAW: an uncompressed DNG (TIFF 6 + DNG 1.4 tags, little-endian, one strip)
holding an RGGB Bayer mosaic of the linear-light image at 14 bits in 16-bit words, with an sRGB colour matrix
and a neutral white balance, so LibRaw (rawpy) develops it back to the image. Canon bodies write CR2/CR3; no
honest CR2 can be made here, and DNG is a RAW format LibRaw reads the way it reads a camera's.
"""

from __future__ import annotations

import struct

import numpy as np

from hwmocks.errors import MockError
from recon.imagefile import imdecode

__all__ = ["dng_from_bgr", "full_size_jpeg"]

_TILE = 1024
#: XYZ (D65) → linear sRGB: the DNG ColorMatrix1 of a camera whose raw channels are linear sRGB
_XYZ_TO_SRGB = (3.2406, -1.5372, -0.4986, -0.9689, 1.8758, 0.0415, 0.0557, -0.2040, 1.0570)


def _decode(jpeg: bytes) -> np.ndarray:
    import cv2

    img = imdecode(jpeg, cv2.IMREAD_COLOR)
    if img is None:
        raise MockError("replay frame: the recorded image does not decode")
    return img


def full_size_jpeg(jpeg: bytes, *, scale: int, seed: int, grain: int = 8, quality: int = 95) -> bytes:
    """The recorded frame ``jpeg`` as the body writes it at ``scale`` × its size (module docstring)."""
    import cv2

    if scale < 1:
        raise MockError(f"replay frame scale must be a whole number >= 1, got {scale}")
    img = _decode(jpeg)
    h, w = img.shape[:2]
    big = cv2.resize(img, (w * scale, h * scale), interpolation=cv2.INTER_LINEAR) if scale > 1 else img
    if grain > 0:
        rng = np.random.default_rng([seed, 0x6A1])
        tile = rng.integers(0, 2 * grain + 1, size=(_TILE, _TILE), dtype=np.uint8)
        ry, rx = (int(v) for v in rng.integers(0, _TILE, 2))
        reps = (-(-big.shape[0] // _TILE) + 1, -(-big.shape[1] // _TILE) + 1)
        field = np.tile(tile, reps)[ry:ry + big.shape[0], rx:rx + big.shape[1]]
        field3 = cv2.merge([field, field, field])
        big = cv2.subtract(cv2.add(big, field3), np.full_like(big, grain))
    ok, enc = cv2.imencode(".jpg", big, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise MockError("replay frame: JPEG encoding failed")
    return enc.tobytes()


def _ifd_value(typ: int, vals: bytes | list[int] | list[tuple[int, int]]) -> tuple[int, bytes]:
    if typ in (1, 2):  # BYTE, ASCII
        raw = bytes(vals)  # type: ignore[arg-type]
        return len(raw), raw
    if typ == 3:
        return len(vals), struct.pack(f"<{len(vals)}H", *vals)
    if typ == 4:
        return len(vals), struct.pack(f"<{len(vals)}I", *vals)
    fmt = "<II" if typ == 5 else "<ii"  # RATIONAL, SRATIONAL
    return len(vals), b"".join(struct.pack(fmt, a, b) for a, b in vals)  # type: ignore[misc]


def dng_from_bgr(bgr: np.ndarray, *, white_level: int = 16383, model: str = "hairbooth replay") -> bytes:
    """An uncompressed Bayer (RGGB) DNG of the 8-bit sRGB image ``bgr`` (OpenCV order; odd sizes lose a row/column)."""
    h, w = bgr.shape[0] & ~1, bgr.shape[1] & ~1
    v = np.arange(256, dtype=np.float64) / 255.0  # the sRGB curve undone by a table: 8-bit in, linear light out
    lut = np.rint(np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4) * white_level).astype("<u2")
    cfa = np.empty((h, w), "<u2")
    cfa[0::2, 0::2] = lut[bgr[0:h:2, 0:w:2, 2]]  # R
    cfa[0::2, 1::2] = lut[bgr[0:h:2, 1:w:2, 1]]  # G
    cfa[1::2, 0::2] = lut[bgr[1:h:2, 0:w:2, 1]]  # G
    cfa[1::2, 1::2] = lut[bgr[1:h:2, 1:w:2, 0]]  # B
    pixels = cfa.tobytes()
    name = model.encode("ascii", "replace") + b"\0"
    tags: list[tuple[int, int, bytes | list[int] | list[tuple[int, int]]]] = [
        (254, 4, [0]), (256, 4, [w]), (257, 4, [h]), (258, 3, [16]), (259, 3, [1]), (262, 3, [32803]),
        (271, 2, b"hairbooth\0"), (272, 2, name), (273, 4, [0]), (277, 3, [1]), (278, 4, [h]),
        (279, 4, [len(pixels)]), (284, 3, [1]), (33421, 3, [2, 2]), (33422, 1, [0, 1, 1, 2]),
        (50706, 1, [1, 4, 0, 0]), (50708, 2, name), (50717, 4, [white_level]),
        (50721, 10, [(round(v * 10000), 10000) for v in _XYZ_TO_SRGB]), (50728, 5, [(1, 1)] * 3), (50778, 3, [21]),
    ]  # sorted by tag, as TIFF requires; 273 StripOffsets is patched below
    extra_at = 8 + 2 + 12 * len(tags) + 4
    entries, extra = [], bytearray()
    for tag, typ, vals in tags:
        count, raw = _ifd_value(typ, vals)
        if len(raw) > 4:
            entries.append((tag, typ, count, struct.pack("<I", extra_at + len(extra))))
            extra += raw + (b"\0" if len(raw) % 2 else b"")
        else:
            entries.append((tag, typ, count, raw.ljust(4, b"\0")))
    data_at = extra_at + len(extra)
    out = bytearray(b"II*\0" + struct.pack("<IH", 8, len(entries)))
    for tag, typ, count, val in entries:
        out += struct.pack("<HHI", tag, typ, count) + (struct.pack("<I", data_at) if tag == 273 else val)
    out += struct.pack("<I", 0) + extra + pixels
    return bytes(out)
