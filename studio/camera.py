"""The virtual DSLR's development of a rendered frame: lens blur, exposure, vignetting, shot and read noise,
sRGB, and the JPEG it writes (what :mod:`studio.render` draws is linear light; this makes it a photo)."""

from __future__ import annotations

import numpy as np
from scipy import special

from studio._raster import _expose
from studio.errors import StudioError
from studio.render import StudioLook

__all__ = ["develop", "encode_jpeg"]

_SRGB_LUT_SIZE = 4096


def _srgb_lut() -> np.ndarray:
    x = np.linspace(0.0, 1.0, _SRGB_LUT_SIZE)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.clip(np.rint(y * 255.0), 0, 255).astype(np.uint8)


_LUT = _srgb_lut()
#: the standard normal distribution in 65536 equally likely levels (its quantiles at the level centres, float32):
#: 16 random bits per sample index it, ten times cheaper than drawing normals (tails cut at 4.3 sigma)
_NORMAL_LEVELS = special.ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)


_DEFAULT_LOOK = StudioLook()


def develop(linear: np.ndarray, *, rng: np.random.Generator, studio: StudioLook = _DEFAULT_LOOK) -> np.ndarray:
    """Linear RGB ``(H, W, 3)`` → ``(H, W, 3)`` uint8 sRGB photo: lens blur, exposure, vignetting, shot + read noise.

    Deterministic in ``rng`` (it draws ``H x W x 3`` 16-bit numbers: the levels of the normal noise samples).
    """
    import cv2

    x: np.ndarray = np.ascontiguousarray(linear, dtype=np.float32)
    if x.ndim != 3 or x.shape[2] != 3:
        raise StudioError(f"develop needs an (H, W, 3) linear image, got shape {x.shape}")
    if studio.psf_sigma > 0:
        x = cv2.GaussianBlur(x, (0, 0), studio.psf_sigma)
    noise = rng.integers(0, 65536, size=x.shape, dtype=np.uint16)
    out = np.empty(x.shape, np.uint8)
    _expose(x, noise, _NORMAL_LEVELS, studio.exposure, studio.vignetting, studio.shot_noise, studio.read_noise**2, _LUT, out)
    return out


def encode_jpeg(rgb: np.ndarray, *, quality: int = 92) -> bytes:
    """``(H, W, 3)`` uint8 RGB → JPEG bytes (OpenCV)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise StudioError("JPEG encoding failed")
    return buf.tobytes()
