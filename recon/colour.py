"""The captured colour of each strand, sampled from the calibrated photos.

Each strand is sampled at a few points along its length (:attr:`ColourConfig.samples`, the root end left
out, where skin shows through). Every sample is projected into every view; a view counts for it when the
sample lands inside the photo and, where the view has a hair depth map, is not hidden behind the hair
surface the view saw (its camera depth at most :attr:`ColourConfig.occlusion_mm` beyond the map's), else
where it lands on the view's hair mask. The strand's colour is the per-channel median of all its counted
pixels in CIELAB, a space whose channels are nearly decorrelated (lightness apart from the two opponent
chroma axes), so the median is robust to the highlights and shadows a few views see. Strands no view sees
(under the outer layer) take the colour of the nearest seen strand by root.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from hairfit.strands import StrandSet
from recon.colmap_model import Camera, Image
from recon.errors import ReconError
from recon.mvs import DepthMap

log = logging.getLogger(__name__)

__all__ = ["ColourConfig", "ColourView", "StrandColours", "hair_colour_name", "sample_strand_colours"]


@dataclass(frozen=True)
class ColourConfig:
    """Settings of :func:`sample_strand_colours`.

    Attributes:
        samples: points per strand that are projected, evenly spaced by arc length.
        skip_root: fraction of each strand's length, from the root, that is not sampled (scalp shows there).
        occlusion_mm: how far behind a view's hair depth a sample may lie and still count as seen, mm.
    """

    samples: int = 6
    skip_root: float = 0.15
    occlusion_mm: float = 4.0

    def __post_init__(self) -> None:
        if int(self.samples) < 1:
            raise ReconError(f"colour samples must be >= 1, got {self.samples}")
        if not 0.0 <= self.skip_root < 1.0:
            raise ReconError(f"colour skip_root must be in [0, 1), got {self.skip_root}")
        if not (math.isfinite(self.occlusion_mm) and self.occlusion_mm > 0):
            raise ReconError(f"colour occlusion_mm must be a positive number of mm, got {self.occlusion_mm}")


@dataclass(frozen=True, eq=False)
class ColourView:
    """One calibrated photo: ``bgr`` ``(H, W, 3)`` uint8 at ``camera``'s size, its pose ``image`` (world →
    camera, mm), and optionally its hair ``mask`` ``(H, W)`` bool and hair ``depth`` map."""

    name: str
    camera: Camera
    image: Image
    bgr: np.ndarray
    mask: np.ndarray | None = None
    depth: DepthMap | None = None


@dataclass(frozen=True, eq=False)
class StrandColours:
    """``rgb`` ``(N, 3)`` float32 linear RGB in [0, 1] per strand; ``seen`` ``(N,)`` bool strands some view
    saw; ``samples`` ``(N,)`` int32 pixels behind each median; ``report`` a JSON-ready summary."""

    rgb: np.ndarray
    seen: np.ndarray
    samples: np.ndarray
    report: dict[str, Any]


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


_RGB_TO_XYZ = np.array([[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750],
                        [0.0193339, 0.1191920, 0.9503041]])
_WHITE = _RGB_TO_XYZ.sum(axis=1)  # D65


def linear_to_lab(rgb: np.ndarray) -> np.ndarray:
    """``(N, 3)`` linear RGB in [0, 1] → CIELAB (D65)."""
    xyz = np.asarray(rgb, dtype=np.float64) @ _RGB_TO_XYZ.T / _WHITE
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[:, 1] - 16, 500 * (f[:, 0] - f[:, 1]), 200 * (f[:, 1] - f[:, 2])], axis=1)


def lab_to_linear(lab: np.ndarray) -> np.ndarray:
    """Inverse of :func:`linear_to_lab`."""
    lab = np.asarray(lab, dtype=np.float64)
    fy = (lab[:, 0] + 16) / 116
    f = np.stack([fy + lab[:, 1] / 500, fy, fy - lab[:, 2] / 200], axis=1)
    xyz = np.where(f > 6 / 29, f**3, 3 * (6 / 29) ** 2 * (f - 4 / 29)) * _WHITE
    return np.clip(xyz @ np.linalg.inv(_RGB_TO_XYZ).T, 0.0, 1.0)


def hair_colour_name(lab: np.ndarray) -> str:
    """A coarse everyday name for a hair colour given as CIELAB ``(3,)``: black, dark brown, brown, light
    brown, blonde, red, grey or white (by lightness, and chroma and hue for red and grey)."""
    lightness, a, b = (float(v) for v in lab)
    chroma, hue = math.hypot(a, b), math.degrees(math.atan2(b, a)) % 360
    if chroma < 6 and lightness > 55:
        return "white" if lightness > 80 else "grey"
    if lightness < 18:
        return "black"
    if chroma > 22 and (hue < 50 or hue > 340) and lightness < 70:
        return "red"
    if lightness < 30:
        return "dark brown"
    if lightness < 45:
        return "brown"
    if lightness < 60:
        return "light brown"
    return "blonde"


def _sample_points(strands: StrandSet, cfg: ColourConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(N * samples, 3)`` points along the strands, evenly by arc length past the skipped root part, and the
    strand of each."""
    k = int(cfg.samples)
    skipped = round(k * cfg.skip_root / (1.0 - cfg.skip_root))
    even = strands.resample(n=max(k + skipped, 2))
    pts = even.points.reshape(strands.n_strands, -1, 3)[:, -k:]
    return pts.reshape(-1, 3).astype(np.float64), np.repeat(np.arange(strands.n_strands), pts.shape[1])


#: sRGB byte -> linear value
_LINEAR_OF_BYTE = _srgb_to_linear(np.arange(256) / 255.0).astype(np.float32)


def _bilinear_linear_rgb(bgr: np.ndarray, px: np.ndarray) -> np.ndarray:
    """``(M, 3)`` float32 linear RGB at COLMAP pixel coordinates (pixel centres at +0.5), interpolated bilinearly
    in linear light from the four neighbouring pixels (gathered as bytes: the photo is never converted whole)."""
    h, w = bgr.shape[:2]
    x = np.clip(px[:, 0] - 0.5, 0, w - 1).astype(np.float32)
    y = np.clip(px[:, 1] - 0.5, 0, h - 1).astype(np.float32)
    x0, y0 = x.astype(np.int64), y.astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    lut = _LINEAR_OF_BYTE
    top = lut[bgr[y0, x0]] * (1 - fx) + lut[bgr[y0, x1]] * fx
    bottom = lut[bgr[y1, x0]] * (1 - fx) + lut[bgr[y1, x1]] * fx
    return (top * (1 - fy) + bottom * fy)[:, ::-1]


#: CIELAB quantum of the medians (far below a visible difference, ~1 ΔE) and the offset that makes values positive
_Q, _Q_OFFSET = 0.01, 200.0


def _group_median(values: np.ndarray, groups: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-group lower median of ``values`` ``(M, C)`` (CIELAB, to :data:`_Q`); groups without values get NaN.
    Returns (medians, counts). One sort of ``group << 16 | quantized value`` per channel."""
    counts = np.bincount(groups, minlength=n)
    out = np.full((n, values.shape[1]), np.nan)
    have = counts > 0
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pick = starts[have] + (counts[have] - 1) // 2
    high = groups.astype(np.int64) << 16
    for c in range(values.shape[1]):
        q = np.clip(np.round((values[:, c] + _Q_OFFSET) / _Q), 0, 0xFFFF).astype(np.int64)
        key = np.sort(high | q)
        out[have, c] = (key[pick] & 0xFFFF) * _Q - _Q_OFFSET
    return out, counts


def sample_strand_colours(strands: StrandSet, views: Sequence[ColourView], *,
                          config: ColourConfig | None = None) -> StrandColours:
    """The colour of each strand (world frame, mm) from the views that see it (see the module doc)."""
    cfg = config or ColourConfig()
    n = strands.n_strands
    pts, owner = _sample_points(strands, cfg) if n else (np.zeros((0, 3)), np.zeros(0, np.int64))
    labs: list[np.ndarray] = []
    whose: list[np.ndarray] = []
    views_used = 0
    for v in views:
        px, z = v.image.project(v.camera, pts)
        h, w = v.bgr.shape[:2]
        ok = (z > 0) & np.isfinite(px).all(axis=1) & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
        if v.depth is not None:
            dpx, dz = v.depth.image.project(v.depth.camera, pts)
            dh, dw = v.depth.depth.shape
            col = np.clip(np.nan_to_num(dpx[:, 0], nan=-1).astype(np.int64), -1, dw)
            row = np.clip(np.nan_to_num(dpx[:, 1], nan=-1).astype(np.int64), -1, dh)
            inside = (col >= 0) & (col < dw) & (row >= 0) & (row < dh)
            surface = np.zeros(len(pts), np.float32)
            surface[inside] = v.depth.depth[row[inside], col[inside]]
            ok &= inside & (surface > 0) & (dz <= surface + cfg.occlusion_mm)
        elif v.mask is not None:
            r = np.clip(np.nan_to_num(px[:, 1]).astype(np.int64), 0, h - 1)
            c = np.clip(np.nan_to_num(px[:, 0]).astype(np.int64), 0, w - 1)
            ok &= v.mask[r, c]
        if not ok.any():
            continue
        views_used += 1
        labs.append(linear_to_lab(_bilinear_linear_rgb(v.bgr, px[ok])).astype(np.float32))
        whose.append(owner[ok])
    if labs:
        med, counts = _group_median(np.concatenate(labs), np.concatenate(whose), n)
    else:
        med, counts = np.full((n, 3), np.nan), np.zeros(n, np.int64)
    seen = counts > 0
    if seen.any() and not seen.all():
        _, nearest = cKDTree(strands.roots[seen]).query(strands.roots[~seen])
        med[~seen] = med[seen][nearest]
    elif not seen.any():
        med[:] = linear_to_lab(np.array([[0.05, 0.035, 0.02]]))  # no view: a neutral dark brown
    rgb = lab_to_linear(med).astype(np.float32)
    overall = np.median(med[seen], axis=0) if seen.any() else med[0] if n else np.array([0.0, 0.0, 0.0])
    srgb = _linear_to_srgb(lab_to_linear(overall[None])[0])
    spread = np.percentile(med[seen, 0], [10, 90]) if seen.any() else np.array([0.0, 0.0])
    seen_fraction = round(float(seen.mean()), 4) if n else 0.0
    report: dict[str, Any] = {
        "name": hair_colour_name(overall),
        "srgb_hex": "#" + "".join(f"{round(float(c) * 255):02x}" for c in srgb),
        "lab": [round(float(x), 2) for x in overall],
        "lightness_p10_p90": [round(float(x), 2) for x in spread],
        "strands_seen": seen_fraction,
        "median_samples_per_strand": float(np.median(counts)) if n else 0.0,
        "views_used": views_used,
    }
    log.info("hair colour %s (%s): %.0f %% of %d strands seen in %d views", report["name"], report["srgb_hex"],
             100 * seen_fraction, n, views_used)
    return StrandColours(rgb, seen, counts.astype(np.int32), report)
