"""Image faults of a replay body: what a mis-focused lens, a blown exposure or a knocked camera does to its frame.

A replay body serves a recorded JPEG; these turn it into the JPEG the faulty body would have written:

* :func:`defocus_jpeg` — the lens focused off the subject: every point spreads into a disc (``blur_px``
  across, pixels of the working size) in linear light, then the sensor's own noise is added back at the level
  measured on the recorded frame (a defocused photo is blurred by the optics *before* the sensor: its grain
  stays sharp, so a sharpness measure cannot be fooled by noise the fault removed).
* :func:`overexpose_jpeg` — ``stops`` more light (a flash at the wrong power, a shutter set slow): linear light
  × 2^stops, clipped at white as the sensor clips.
* :func:`rotate_view_jpeg` — the camera bumped about its own centre: for a pure rotation ``R`` of the camera
  (camera frame, OpenCV axes) the image of every point, near or far, moves by the homography ``K R K⁻¹``, so
  the rotated camera's frame is the recorded one warped by it — exact except for the thin strip at the border
  that the recorded frame never saw (filled by reflecting the frame, as a booth's backdrop continues).

Every function takes and returns JPEG bytes; ``K`` is of the frame's own size (scale a working-size calibration
by the frame's size over the calibration's).
"""

from __future__ import annotations

import numpy as np

from hwmocks.errors import MockError
from recon.imagefile import imdecode

__all__ = ["bump_rotation", "defocus_jpeg", "overexpose_jpeg", "rotate_view_jpeg"]

_GAMMA = 2.2  # the replay frames' tone curve, near enough sRGB for light arithmetic


def _decode(jpeg: bytes) -> np.ndarray:
    import cv2

    img = imdecode(jpeg, cv2.IMREAD_COLOR)
    if img is None:
        raise MockError("replay frame: the recorded image does not decode")
    return img


def _encode(img: np.ndarray, quality: int) -> bytes:
    import cv2

    ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise MockError("replay frame: JPEG encoding failed")
    return enc.tobytes()


def _to_linear(img: np.ndarray) -> np.ndarray:
    return np.power(img.astype(np.float32) / 255.0, _GAMMA)


def _to_8bit(lin: np.ndarray) -> np.ndarray:
    return np.clip(np.power(np.clip(lin, 0.0, 1.0), 1.0 / _GAMMA) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _noise_sigma(img: np.ndarray) -> float:
    """The frame's grain (8-bit levels, per channel): the robust spread of its finest band (Immerkær's estimate
    from the median absolute deviation of a Laplacian-like 3×3 difference, which image structure barely moves)."""
    import cv2

    g = img.astype(np.float32).mean(axis=2)
    k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    r = cv2.filter2D(g, -1, k, borderType=cv2.BORDER_REFLECT)
    # the 3x3 kernel has a norm of 6: one level of white noise reads 6 after it
    return float(np.median(np.abs(r)) / 0.6745 / 6.0)


def defocus_jpeg(jpeg: bytes, *, blur_px: float, scale: float = 1.0, seed: int = 0, quality: int = 95) -> bytes:
    """The frame of a body whose lens is focused off the subject (module docstring); ``blur_px`` is the blur disc's
    diameter in working-size pixels, ``scale`` the frame's size over the working size."""
    import cv2

    if not blur_px > 0:
        raise MockError(f"defocus blur must be > 0 px, got {blur_px!r}")
    img = _decode(jpeg)
    sigma_noise = _noise_sigma(img)
    r = max(0.5, 0.5 * float(blur_px) * float(scale))
    n = int(np.ceil(r))
    yy, xx = np.mgrid[-n:n + 1, -n:n + 1]
    disc = (xx**2 + yy**2 <= r * r).astype(np.float32)
    disc /= disc.sum()
    lin = cv2.filter2D(_to_linear(img), -1, disc, borderType=cv2.BORDER_REFLECT)
    out = _to_8bit(lin).astype(np.float32)
    rng = np.random.default_rng([seed, 0xDEF0C5])
    out += rng.normal(0.0, sigma_noise, out.shape).astype(np.float32)
    return _encode(np.clip(out + 0.5, 0, 255).astype(np.uint8), quality)


def overexpose_jpeg(jpeg: bytes, *, stops: float, quality: int = 95) -> bytes:
    """The frame with ``stops`` more exposure (linear light × 2^stops, clipped at white)."""
    if not np.isfinite(stops):
        raise MockError(f"overexposure must be a finite number of stops, got {stops!r}")
    img = _decode(jpeg)
    return _encode(_to_8bit(_to_linear(img) * float(2.0 ** float(stops))), quality)


def bump_rotation(degrees: float) -> np.ndarray:
    """The rotation (3×3, camera frame) of a body knocked by ``degrees``: about the axis halfway between its x
    (tilt) and y (pan) axes, so the picture moves diagonally — neither along a row nor a column of the rig."""
    import cv2

    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    rot, _ = cv2.Rodrigues(axis * np.deg2rad(float(degrees)))
    return np.asarray(rot, dtype=np.float64)


def rotate_view_jpeg(jpeg: bytes, *, K: np.ndarray, R: np.ndarray, quality: int = 95) -> bytes:
    """The frame the same body takes after turning by ``R`` about its centre: warped by ``K R K⁻¹``.

    ``K`` (3×3 intrinsics of this frame's size, px), ``R`` (3×3, old camera frame → new camera frame)."""
    import cv2

    img = _decode(jpeg)
    K = np.asarray(K, dtype=np.float64)
    H = K @ np.asarray(R, dtype=np.float64) @ np.linalg.inv(K)
    h, w = img.shape[:2]
    out = cv2.warpPerspective(img, H, (w, h), flags=cv2.INTER_LANCZOS4, borderMode=cv2.BORDER_REFLECT_101)
    return _encode(out, quality)
