"""Automatic hair segmentation of one photo: clean-plate difference + oriented-texture cue + GrabCut.

Hu et al. 2014 replace the 5-minutes-a-photo manual GrabCut of earlier hair capture with an automatic
pipeline that may leave outliers (their fitting is robust). Ours, per view:

1. **Foreground** (only with a clean plate): ``max_channel |blur(image) - blur(plate)| > plate_threshold``
   (8-bit levels after a ``plate_blur`` px Gaussian on both, which tames sensor and JPEG noise), opened
   with a 3×3 square to drop speckles. Everything else is sure background.
2. **Texture** (always): hair is a dense field of thin oriented ridges; skin, clothes and the booth are
   smooth. The grey image minus its ``median_ksize`` median keeps thin ridges and drops step edges and
   shading (a median preserves edges, so silhouettes and clothing folds, which fool a plain filter bank,
   mostly vanish); the oriented Gabor bank of :mod:`recon.orient2d` (``texture_orientations`` bins) gives
   the Paris peakedness of that residual, smoothed by a ``texture_sigma`` px Gaussian: ``E``. Thresholds are
   multiples of the view's *noise floor*, what ``E`` reads on the smooth parts of the photo. Without a plate it
   is the ``floor_percentile`` percentile of ``E`` over the frame (assumes at least that share of the frame is
   smooth: true for head-and-shoulders shots in a plain booth, false before a patterned wall, whose weave
   reads as strong as hair). With a plate it is measured where the plate says there is no subject, on the
   photo minus the plate: there the booth, however textured, cancels and only the two noise draws remain, so
   the same percentile of that difference's ``E`` over the background, divided by √2, is one photo's noise
   floor (the lesser of this and the frame's percentile is taken, as either can only be inflated: by scene
   texture, or by whatever else differs between photo and plate). Texture present in the plate is thus
   background whatever its energy: it sets neither the floor nor, outside the foreground, any label.
3. **GrabCut labels**: sure hair = ``E > sure_texture · floor`` (with a plate: the texture smoothed at
   ``seed_sigma_plate`` px above ``sure_texture_plate · floor``, inside the foreground) opened with a disk
   of up to ``seed_open_radius`` px (a radius that keeps >= ``min_seed_px`` pixels is taken, so thin hair
   such as a hairline crescent still gets seeds): the opening removes the thin bands that remaining edges
   and booth lines leave. Probable hair = ``E > probable_texture · floor`` within ``probable_near`` px of
   sure hair (``probable_near_plate`` with a plate); sure non-hair = ``E < smooth_texture · floor`` eroded
   by ``smooth_erode`` px (skin, clothes, backdrop interiors), the image border and (with a plate) the
   background; the rest is probable non-hair (note that GrabCut learns its non-hair colours from these too,
   so hair left there pulls the cut toward non-hair: the labels must leave little hair in it).
   ``cv2.grabCut`` (mask initialisation, ``grabcut_iterations`` rounds) then learns hair and non-hair colour
   GMMs from these labels and cuts, at ``grabcut_scale`` of the resolution, on the labels' bounding box.
4. **Clean-up** at full resolution: the cut is upsampled, kept only where the foreground says so (a plate
   gives the hair silhouette to the pixel) and where the texture at ``post_sigma`` px exceeds
   ``min_texture · floor`` (it trims smooth skin that the colour model let in along the hairline).

Measured IoU against the synthetic shoots' ground-truth masks (``benchmarks/bench_segment.py``, six styles,
six views each): pooled over a style's views 0.90–0.96 with plates and 0.90–0.97 without (mean 0.93 both);
single views mostly 0.84–0.98, but a view that sees only a thin strip of hair (a ponytail from the front)
scores about 0.3, since a band of forehead skin along the hairline outweighs the few hair pixels. In the
textured booth (``--texture textured``: patterned wall, striped shirt, pores, brows; wavy, long straight,
curly) the mean is 0.93 with plates (0.095 before the plate-difference floor), about what the textured
subject alone gives before a plain wall. **Without a plate a textured wall still defeats it** (mean about
0.01): the weave's ``E`` is as high as hair's, so no floor separates them (a floor at the true noise level,
tried, makes the wall hair instead: 0.07 on wavy and curly); a booth with a patterned backdrop needs its
clean plates.

Units: pixels of the input image; intensities are 8-bit levels (plate) or noise-floor multiples (texture).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, fields

import cv2
import numpy as np

from recon.errors import ReconError
from recon.orient2d import bank_response, gabor_kernels
from recon.parallel import map_threads

__all__ = ["SegmentConfig", "SegmentCues", "SegmentationError", "hair_cues", "mask_iou", "segment_hair", "segment_hairs"]

log = logging.getLogger(__name__)


class SegmentationError(ReconError, ValueError):
    """Bad input to hair segmentation (image/plate/mask shapes or dtypes, config values)."""


@dataclass(frozen=True)
class SegmentConfig:
    """Thresholds and sizes of :func:`segment_hair` (see the module docstring for the method).

    Attributes:
        plate_threshold: 8-bit levels of max-channel difference from the clean plate that count as foreground.
        plate_blur: Gaussian sigma (px) applied to image and plate before differencing.
        median_ksize: median filter size (px, odd >= 3) whose residual carries the strand texture.
        texture_orientations: orientations of the texture filter bank (>= 4).
        texture_radius: kernel half-size (px) of that bank.
        texture_sigma_across, texture_sigma_along, texture_wavelength: the bank's Gabor shape (px). Its own,
            not the orientation maps': the maps' filter is tuned to pick the angle of 1–3 px strands under
            coarse shading (wavelength 3), while this cue must respond to any hair texture, combed straight
            hair's broader bands included (wavelength 4 keeps long-straight and ponytail IoU at 0.90–0.95,
            where wavelength 3 measured 0.74).
        texture_sigma: Gaussian sigma (px) that turns peakedness into the local texture ``E``.
        floor_percentile: percentile of ``E`` taken as the noise floor: over the frame, and with a plate also
            over the background of the photo-minus-plate difference (divided by √2; the lesser is taken).
        sure_texture, probable_texture, smooth_texture: ``E`` thresholds (noise-floor multiples) of sure hair,
            probable hair and sure non-hair; must increase smooth < probable < sure.
        seed_sigma_plate, sure_texture_plate: with a plate, sure hair is the texture smoothed at this sigma (px)
            above this multiple instead: the plate already masks the booth lines whose thin bands the sharper
            texture avoids, and smoother seeds cover smooth (combed, straight) hair more contiguously, which
            keeps hair out of GrabCut's non-hair colour model (measured: a back view of layered hair went
            from IoU 0.15 to 0.92).
        seed_open_radius: largest disk radius (px) of the opening that cleans the sure-hair seeds.
        min_seed_px: fewest sure-hair pixels accepted before a smaller opening radius (of 14, 10, 7, 4, 2 px) is tried.
        probable_near: without a plate, probable hair must lie within this distance (px) of sure hair (drops
            the bands that booth lines and silhouettes leave in the texture).
        probable_near_plate: the same with a plate, whose foreground already excludes most such bands.
        smooth_erode: erosion radius (px) of the sure non-hair (smooth) region.
        border_px: image border (px) labelled sure non-hair.
        grabcut_scale: resolution factor of the GrabCut run (0 < s <= 1; 0.5 is 4x cheaper, boundary restored by step 4).
        grabcut_iterations: GrabCut rounds (>= 1).
        post_sigma: Gaussian sigma (px) of the texture used by the final clean-up.
        min_texture: final hair pixels need texture above this noise-floor multiple (0: no texture clean-up).
    """

    plate_threshold: float = 15.0
    plate_blur: float = 1.0
    median_ksize: int = 5
    texture_orientations: int = 8
    texture_radius: int = 5
    texture_sigma_across: float = 2.0
    texture_sigma_along: float = 4.0
    texture_wavelength: float = 4.0
    texture_sigma: float = 2.0
    seed_sigma_plate: float = 4.0
    floor_percentile: float = 25.0
    sure_texture: float = 4.0
    sure_texture_plate: float = 3.5
    probable_texture: float = 2.2
    smooth_texture: float = 1.6
    seed_open_radius: int = 14
    min_seed_px: int = 2000
    probable_near: int = 10
    probable_near_plate: int = 60
    smooth_erode: int = 5
    border_px: int = 2
    grabcut_scale: float = 0.5
    grabcut_iterations: int = 4
    post_sigma: float = 2.0
    min_texture: float = 1.6

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise SegmentationError(f"{f.name} must be a finite number >= 0, got {v!r}")
        ints = ("median_ksize", "texture_orientations", "texture_radius", "seed_open_radius", "min_seed_px")
        for name in (*ints, "probable_near", "probable_near_plate", "smooth_erode", "border_px", "grabcut_iterations"):
            if not isinstance(getattr(self, name), int):
                raise SegmentationError(f"{name} must be an integer, got {getattr(self, name)!r}")
        if self.median_ksize < 3 or self.median_ksize % 2 == 0:
            raise SegmentationError(f"median_ksize must be odd and >= 3 px, got {self.median_ksize}")
        for name in ("texture_sigma_across", "texture_sigma_along", "texture_wavelength"):
            if getattr(self, name) <= 0:
                raise SegmentationError(f"{name} must be > 0 px, got {getattr(self, name)}")
        if self.texture_radius < 1:
            raise SegmentationError(f"texture_radius must be >= 1 px, got {self.texture_radius}")
        if self.texture_orientations < 4:
            raise SegmentationError(f"texture_orientations must be >= 4, got {self.texture_orientations}")
        if not self.smooth_texture < self.probable_texture < self.sure_texture:
            raise SegmentationError(
                f"texture thresholds must increase smooth < probable < sure, got "
                f"{self.smooth_texture} / {self.probable_texture} / {self.sure_texture}"
            )
        if not 0 < self.floor_percentile < 100:
            raise SegmentationError(f"floor_percentile must be in (0, 100), got {self.floor_percentile}")
        if not 0 < self.grabcut_scale <= 1:
            raise SegmentationError(f"grabcut_scale must be in (0, 1], got {self.grabcut_scale}")
        if self.grabcut_iterations < 1:
            raise SegmentationError(f"grabcut_iterations must be >= 1, got {self.grabcut_iterations}")
        for name in ("texture_sigma", "seed_sigma_plate", "post_sigma"):
            if getattr(self, name) <= 0:
                raise SegmentationError(f"{name} must be > 0 px, got {getattr(self, name)}")
        if self.sure_texture_plate <= self.smooth_texture:
            raise SegmentationError(
                f"sure_texture_plate ({self.sure_texture_plate}) must exceed smooth_texture ({self.smooth_texture})"
            )


@dataclass(frozen=True)
class SegmentCues:
    """The cues of one view (all ``(H, W)``), for inspection and tests.

    Attributes:
        foreground: bool, differs from the clean plate; None without a plate.
        texture: float32 ``E`` in noise-floor multiples (1 ≈ the smooth parts of the frame).
        fine_texture: float32 the same at ``post_sigma`` (used by the final clean-up).
        labels: uint8 GrabCut initial labels (``cv2.GC_BGD``, ``GC_FGD``, ``GC_PR_BGD``, ``GC_PR_FGD``).
        floor: the noise floor (peakedness units: grey levels in [0, 1] times the kernels' gain).
    """

    foreground: np.ndarray | None
    texture: np.ndarray
    fine_texture: np.ndarray
    labels: np.ndarray
    floor: float


def _check_bgr(name: str, a: np.ndarray) -> None:
    if not isinstance(a, np.ndarray) or a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise SegmentationError(
            f"{name} must be an (H, W, 3) uint8 BGR array, got {getattr(a, 'shape', type(a))} {getattr(a, 'dtype', '')}"
        )


def _disk(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _texture_bank(config: SegmentConfig) -> np.ndarray:
    return gabor_kernels(
        config.texture_orientations,
        sigma_across=config.texture_sigma_across,
        sigma_along=config.texture_sigma_along,
        wavelength=config.texture_wavelength,
        radius=config.texture_radius,
    )


def _plate_noise_floor(
    grey8: np.ndarray, plate8: np.ndarray, fg: np.ndarray, bank: np.ndarray, config: SegmentConfig
) -> float | None:
    """The noise floor measured on the photo-minus-plate difference over the background, or None.

    Where no subject is, photo and plate show the same booth, so their difference is the sum of two independent
    noise draws (sensor, JPEG) and of nothing the booth draws, however textured: the ``floor_percentile``
    percentile of its texture ``E`` over the background (eroded by the filters' reach, so their footprint stays
    off the subject), divided by √2 (``E`` is proportional to its input's amplitude, and the difference's noise
    is √2 one draw's), is the floor of one photo's smooth parts. None when the eroded background holds
    fewer than ``min_seed_px`` pixels.
    """
    margin = 2 * (config.texture_radius + math.ceil(3 * config.texture_sigma)) + 1
    bg = cv2.erode((~fg).astype(np.uint8), np.ones((margin, margin), np.uint8), borderValue=1).astype(bool)
    if int(np.count_nonzero(bg)) < config.min_seed_px:
        return None
    # offset by 128 levels so the difference stays uint8 (what cv2's median takes at every size); noise is far inside
    diff8 = np.clip(grey8.astype(np.int16) - plate8.astype(np.int16) + 128, 0, 255).astype(np.uint8)
    residual = (diff8.astype(np.float32) - cv2.medianBlur(diff8, config.median_ksize).astype(np.float32)) * np.float32(1 / 255)
    _, peak = bank_response(residual, bank)
    e = cv2.GaussianBlur(peak, (0, 0), config.texture_sigma)
    return float(np.percentile(e[bg], config.floor_percentile)) / math.sqrt(2.0)


def hair_cues(image: np.ndarray, *, plate: np.ndarray | None = None, config: SegmentConfig = SegmentConfig()) -> SegmentCues:
    """Steps 1–3 of the module docstring: foreground, texture and the GrabCut initial labels of one view."""
    _check_bgr("image", image)
    if plate is not None:
        _check_bgr("plate", plate)
        if plate.shape != image.shape:
            raise SegmentationError(f"plate shape {plate.shape} differs from the image's {image.shape}")
    h, w = image.shape[:2]
    fg = None
    if plate is not None:
        a = cv2.GaussianBlur(image, (0, 0), config.plate_blur) if config.plate_blur > 0 else image
        b = cv2.GaussianBlur(plate, (0, 0), config.plate_blur) if config.plate_blur > 0 else plate
        diff = cv2.absdiff(a, b).max(axis=2)
        fg8 = (diff > config.plate_threshold).astype(np.uint8)
        fg = cv2.morphologyEx(fg8, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)

    grey8 = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    bank = _texture_bank(config)
    residual = (grey8.astype(np.float32) - cv2.medianBlur(grey8, config.median_ksize).astype(np.float32)) * np.float32(1 / 255)
    _, peak = bank_response(residual, bank)
    tex: np.ndarray = cv2.GaussianBlur(peak, (0, 0), config.texture_sigma)
    floor = float(np.percentile(tex, config.floor_percentile))
    if plate is not None and fg is not None:
        plate_floor = _plate_noise_floor(grey8, cv2.cvtColor(plate, cv2.COLOR_BGR2GRAY), fg, bank, config)
        if plate_floor is not None:
            floor = min(floor, plate_floor)
    floor = max(floor, 1e-6)
    tex *= np.float32(1.0 / floor)
    fine = cv2.GaussianBlur(peak, (0, 0), config.post_sigma) * np.float32(1.0 / floor)

    if fg is None:
        hi = (tex > config.sure_texture).astype(np.uint8)
    else:  # smoother seeds: with the booth masked out by the plate, contiguity matters more than thin bands
        seed_tex = cv2.GaussianBlur(peak, (0, 0), config.seed_sigma_plate) * np.float32(1.0 / floor)
        hi = (seed_tex > config.sure_texture_plate).astype(np.uint8) & fg.astype(np.uint8)
    sure = np.zeros((h, w), bool)
    radii = [r for r in (14, 10, 7, 4, 2) if r < config.seed_open_radius]
    for r in [config.seed_open_radius, *radii]:
        sure = cv2.morphologyEx(hi, cv2.MORPH_OPEN, _disk(r)).astype(bool) if r > 0 else hi.astype(bool)
        if sure.sum() >= config.min_seed_px:
            break
    near_px = config.probable_near if fg is None else config.probable_near_plate
    # distance to the nearest seed (exact Euclidean), cheaper than dilating with a 121-px disk
    near = cv2.distanceTransform((~sure).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= near_px
    probable = (tex > config.probable_texture) & near
    smooth: np.ndarray = (tex < config.smooth_texture).astype(np.uint8)
    if config.smooth_erode > 0:
        smooth = cv2.erode(smooth, _disk(config.smooth_erode))

    labels = np.full((h, w), cv2.GC_PR_BGD, np.uint8)
    labels[probable] = cv2.GC_PR_FGD
    labels[sure] = cv2.GC_FGD
    labels[smooth.astype(bool)] = cv2.GC_BGD
    if fg is not None:
        labels[~fg] = cv2.GC_BGD
    border = config.border_px
    if border > 0:
        labels[:border] = cv2.GC_BGD
        labels[-border:] = cv2.GC_BGD
        labels[:, :border] = cv2.GC_BGD
        labels[:, -border:] = cv2.GC_BGD
    return SegmentCues(fg, tex, fine, labels, floor)


def _grabcut(image: np.ndarray, labels: np.ndarray, config: SegmentConfig) -> np.ndarray:
    """GrabCut on the bounding box of the non-sure-background labels at ``grabcut_scale``; (H, W) bool hair."""
    h, w = labels.shape
    out = np.zeros((h, w), bool)
    hair_like = (labels == cv2.GC_FGD) | (labels == cv2.GC_PR_FGD)
    if not hair_like.any():
        return out
    open_ = labels != cv2.GC_BGD
    rows = np.flatnonzero(open_.any(axis=1))
    cols = np.flatnonzero(open_.any(axis=0))
    pad = 16
    y0, y1 = max(0, rows[0] - pad), min(h, rows[-1] + 1 + pad)
    x0, x1 = max(0, cols[0] - pad), min(w, cols[-1] + 1 + pad)
    img = image[y0:y1, x0:x1]
    lab = labels[y0:y1, x0:x1]
    s = config.grabcut_scale
    if s < 1:
        size = (max(1, round((x1 - x0) * s)), max(1, round((y1 - y0) * s)))
        img_s = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        lab_s = cv2.resize(lab, size, interpolation=cv2.INTER_NEAREST)
    else:
        img_s, lab_s = np.ascontiguousarray(img), lab.copy()
    fg_s = (lab_s == cv2.GC_FGD) | (lab_s == cv2.GC_PR_FGD)
    bg_s = (lab_s == cv2.GC_BGD) | (lab_s == cv2.GC_PR_BGD)
    if fg_s.sum() < 10 or bg_s.sum() < 10:  # too few samples for either colour model: keep the texture labels
        cut = fg_s
    else:
        bgd = np.zeros((1, 65), np.float64)
        fgd = np.zeros((1, 65), np.float64)
        cv2.setRNGSeed(0)  # GrabCut seeds its GMMs with k-means on cv2's (per-thread) RNG: make views reproducible
        # cv2's stub types rect as a required Sequence[int]; the binding takes None, and GC_INIT_WITH_MASK ignores it
        cv2.grabCut(img_s, lab_s, None, bgd, fgd, config.grabcut_iterations, cv2.GC_INIT_WITH_MASK)  # type: ignore[call-overload]
        cut = (lab_s == cv2.GC_FGD) | (lab_s == cv2.GC_PR_FGD)
    if s < 1:
        up = cv2.resize(cut.astype(np.uint8) * 255, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR) > 127
    else:
        up = cut
    out[y0:y1, x0:x1] = up
    return out


def segment_hair(
    image: np.ndarray,
    *,
    plate: np.ndarray | None = None,
    config: SegmentConfig = SegmentConfig(),
) -> np.ndarray:
    """Hair mask of one photo, fully automatic.

    Args:
        image: ``(H, W, 3)`` uint8 BGR photo.
        plate: ``(H, W, 3)`` uint8 BGR clean plate of the same camera (the empty booth), or None.
        config: thresholds and sizes.

    Returns ``(H, W)`` bool, True on hair. It may hold a few outliers (skin along the hairline, clothing
    edges next to hair); an image without textured regions gives an all-False mask.
    """
    t0 = time.perf_counter()
    cues = hair_cues(image, plate=plate, config=config)
    mask = _grabcut(image, cues.labels, config)
    if cues.foreground is not None:
        mask &= cues.foreground
    if config.min_texture > 0:
        mask &= cues.fine_texture > config.min_texture
    log.debug(
        "segmented %dx%d view (%s plate): %d hair px in %.2f s",
        image.shape[1],
        image.shape[0],
        "with" if plate is not None else "no",
        int(mask.sum()),
        time.perf_counter() - t0,
    )
    return mask


def segment_hairs(
    images: Iterable[np.ndarray],
    plates: Iterable[np.ndarray | None] | None = None,
    *,
    config: SegmentConfig = SegmentConfig(),
    workers: int = 2,
) -> list[np.ndarray]:
    """:func:`segment_hair` of many views on ``workers`` threads (cv2, GrabCut included, releases the GIL).

    ``plates`` (one per image, None entries allowed) default to None. While it runs with ``workers > 1``,
    cv2's process-wide thread count is set to 1 (restored afterwards), so each view stays on its thread.
    """
    imgs = list(images)
    pls: list[np.ndarray | None] = [None] * len(imgs) if plates is None else list(plates)
    if len(pls) != len(imgs):
        raise SegmentationError(f"got {len(imgs)} images but {len(pls)} plates")
    if workers < 1:
        raise SegmentationError(f"workers must be >= 1, got {workers}")
    t0 = time.perf_counter()
    out = map_threads(lambda ip: segment_hair(ip[0], plate=ip[1], config=config), zip(imgs, pls, strict=True),
                      workers=workers)
    log.info("segmented %d views in %.2f s (%d threads)", len(out), time.perf_counter() - t0, workers)
    return out


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two ``(H, W)`` masks (nonzero = set); 1.0 when both are empty."""
    a = np.asarray(a).astype(bool, copy=False)
    b = np.asarray(b).astype(bool, copy=False)
    if a.shape != b.shape:
        raise SegmentationError(f"mask shapes differ: {a.shape} vs {b.shape}")
    union = int(np.count_nonzero(a | b))
    return 1.0 if union == 0 else int(np.count_nonzero(a & b)) / union
