"""Dense 2D hair orientation maps from photos: an oriented filter bank with iterated refinement.

The method of Paris et al. 2004 as used by Luo et al. 2012 (and by Chai et al. 2012) for multi-view hair
capture, which Hu et al. 2014 take as the input of their stereo:

1. **Filter bank.** The grey image (float32 in [0, 1]) is filtered with ``n_orientations`` even-symmetric
   Gabor kernels ``K_φ(s, d) = exp(-s²/2σ_along² - d²/2σ_across²) · cos(2π d / λ)`` (``s`` along the strand
   direction ``φ``, ``d`` across it; made zero-mean so flat regions answer 0). A strand is a thin ridge, so
   ``|K_φ * I|`` peaks at the bin ``φ`` of its direction. Filtering is ``cv2.filter2D`` per orientation
   (the image is cropped to the mask's bounding box first, with a margin that keeps every pass exact).
   **Why λ = 3 px** (not Luo/Chai's 4): the pass band must sit on the strands and clear of the hair's coarse
   shading. Tight curls (ringlets: ~10 px coil radius, ~30 px pitch at booth distance) modulate the brightness
   at 7–20 px periods (coil fronts lit, gaps between coils dark): 3–5x the power of wavy hair at 0.10–0.15
   cycles/px, while the strand band (0.25–0.45 c/px) is the same. The λ = 4, σ_across = 2 kernel still passes
   15–40 % of its peak gain there and peaks at 0.26 c/px, below most of the strand band; on the curly shoot it
   measures 13.4° median error on the confident half (11.0° with the shading removed by a high-pass pre-filter
   first). At λ = 3 that gain is 2–5 %, the peak at 0.34 c/px, and the error 9.2°, with the other styles at
   most 0.15° worse (66-view wavy shoot: 6.13° → 6.26°; most 6-view style shoots 0.1–0.4° better). The
   curvature itself is not the limit: on analytic 1-px concentric rings of 6–15 px radius the λ = 3 bank
   measures 2.0° (λ = 4: 1.1°). A shorter along-strand envelope, multi-scale (per-pixel strongest normalised
   response of λ = 3 and 4), quadrature energy, pooled responses, a high-pass pre-filter, along-strand
   (anisotropic) refinement and other confidence measures all measured worse on the curls or within 0.3° of
   this (6-view synthetic shoots, seeds 2 and 3).
2. **Orientation** is the argmax bin, refined to sub-bin precision by a parabola through the peak and its
   two (circular) neighbours.
3. **Confidence** is the response's peakedness, the spread of the responses around the maximum
   (Paris et al. 2004; Luo et al. 2012): ``w = sqrt(Σ_φ d(φ, φ̃) · (|F_φ| - |F_φ̃|)²)`` with ``d`` the
   sign-free angular distance (rad). A clean ridge gives a sharp peak (large ``w``), isotropic texture,
   flat skin or noise a flat response (small ``w``).
4. **Iterated refinement** (Luo et al. 2012): the confidence-weighted orientation field, as the doubled-angle
   vector field ``w · (cos 2θ, sin 2θ)`` (sign-free), is re-filtered ``iterations`` times with a Gaussian of
   ``refine_sigma`` px; each pass takes the new angle from the filtered vector, and the new weight
   ``|v̄|² / w̄`` (filtered magnitude times coherence ``|v̄| / w̄``), so consistent neighbourhoods gain and
   pixels among conflicting votes lose. Only pixels inside the mask vote. On the synthetic shoots this
   cuts the first pass's median error by a quarter to more than a half (λ = 4 bank, wavy: 7.0° → 5.2° on
   the confident half, 11.5° → 6.4° overall; λ = 3, curly: 23° → 9.2°); re-applying the oriented bank to
   the confidence map instead (Chai et al. 2012) measured slightly worse than the first pass alone there.
   The rest of the curls' error is mostly the minority of pixels whose true direction differs from their
   neighbourhood's (true angle 40–110°, away from the ringlets' dominant ~150° coil fronts: 19 % of the truth
   hair, 28° median error, which the raw bank already misses at 31°): the truth itself smoothed with a σ = 2–3
   px Gaussian is 5–7° off on those shoots, so a local estimator of this scale has at most a few degrees more
   to gain.

Output convention (as :mod:`recon.shoot`): angle ``θ ∈ [0, π)`` (rad) of the strand direction in the image
plane, measured from +u (right, increasing column) toward +v (down, increasing row). The confidence is the
last pass's ``w`` divided by its ``confidence_percentile`` percentile over the mask and clipped to [0, 1],
so 1 means "as sure as the most certain hair of this view" (a per-view, relative scale: it weights views
against each other only through their own distributions). Outside the mask both maps are 0; the angle is
also 0 wherever the confidence is 0 (undefined).

Files (:func:`save_orientation_map`): the angle as a 16-bit PNG in :func:`recon.shoot.encode_orientation`'s
code (0 = no orientation, ``v ∈ [1, 65535]`` ↦ ``θ = (v - 1) π / 65535``) at ``path``, and the confidence as a
16-bit PNG ``round(65535 · w)`` (at least 1 where ``w > 0``) at ``<stem>.conf.png`` beside it. PNG is lossless;
the only loss is the 16-bit quantization (angle step 4.8e-5 rad, confidence step 1.5e-5).

Speed: all arrays float32; ``n_orientations`` ``cv2.filter2D`` calls on the bounding box (11×11 kernels,
filtered directly: OpenCV's DFT path for larger ones is slower here, see ``radius``), a compiled (numba,
GIL-free) kernel for argmax, sub-bin refinement and confidence, and separable Gaussians for the
refinement, so :func:`orientation_maps` runs one view per thread (cv2 and the kernel release the GIL).
"""

from __future__ import annotations

import functools
import logging
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numba as nb
import numpy as np

from recon.errors import ReconError
from recon.imagefile import imread
from recon.parallel import map_threads
from recon.shoot import decode_orientation, encode_orientation

__all__ = [
    "OrientConfig",
    "OrientationError",
    "OrientationFileMissing",
    "OrientationMap",
    "angular_difference",
    "bank_response",
    "confidence_path",
    "filter_bank",
    "gabor_kernels",
    "load_orientation_map",
    "orientation_map",
    "orientation_maps",
    "orientation_preview",
    "save_orientation_map",
]

log = logging.getLogger(__name__)


class OrientationError(ReconError, ValueError):
    """Bad input to orientation estimation (shapes, dtypes, config) or a malformed orientation-map file."""


class OrientationFileMissing(ReconError, FileNotFoundError):
    """An orientation-map file (angle or confidence PNG) does not exist or cannot be read."""


@dataclass(frozen=True)
class OrientConfig:
    """Filter bank and refinement parameters (lengths in pixels of the input image).

    Attributes:
        n_orientations: filter orientations over [0, π) (>= 32; bin spacing π / n).
        sigma_across: Gaussian envelope across the strand, px.
        sigma_along: Gaussian envelope along the strand, px: longer averages more noise away but bends less.
            (Luo/Chai use 1.8 / 2.4 at λ = 4; 2 / 3 at λ = 3 measured best on the synthetic shoots' 1-px
            strands, 0.1–0.3° better than 2 / 4 on curls, no worse on the other styles.)
        wavelength: cosine period across the strand, px. 3 keeps the kernel's gain below 5 % of its peak at
            periods over 7 px, so curls' coil-scale shading does not steer the angle (module docstring); 4
            (Luo/Chai) passes 15–40 % there (curly 13.4° instead of 9.2°), 2.5 nears the pixel grid's limit.
            The price: on clean tight arcs (rings of 6–15 px radius) 2.0° instead of 1.1°. (:mod:`recon.segment`
            keeps its own texture kernel at λ = 4, σ_along = 4: ``SegmentConfig.texture_*``.)
        radius: kernel half-size, px (kernels are ``2·radius + 1`` square). 5 (11×11) stays under the size at
            which ``cv2.filter2D`` switches to its DFT path (area >= 130), which is 3–7x slower per call for these
            crops; it cuts the envelope at 1.67 ``sigma_along`` (a larger kernel measured no better).
        iterations: refinement passes over the confidence-weighted orientation field (Luo: 2–3; 0: none).
        refine_sigma: Gaussian sigma (px) of each refinement pass. 3 (with 2 passes) measured as well as
            3 passes of 2.5 and 0.3° better than 2 on curls, and the same as 2 on analytic tight rings.
        confidence_percentile: percentile of the final raw confidence over the mask that maps to 1.
    """

    n_orientations: int = 32
    sigma_across: float = 2.0
    sigma_along: float = 3.0
    wavelength: float = 3.0
    radius: int = 5
    iterations: int = 2
    refine_sigma: float = 3.0
    confidence_percentile: float = 99.0

    def __post_init__(self) -> None:
        if not isinstance(self.n_orientations, int) or self.n_orientations < 32:
            raise OrientationError(f"n_orientations must be an integer >= 32, got {self.n_orientations!r}")
        for name in ("sigma_across", "sigma_along", "wavelength", "refine_sigma"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise OrientationError(f"{name} must be a finite number > 0 (px), got {v!r}")
        if not isinstance(self.radius, int) or not 1 <= self.radius <= 64:
            raise OrientationError(f"radius must be an integer in [1, 64] px, got {self.radius!r}")
        if not isinstance(self.iterations, int) or not 0 <= self.iterations <= 10:
            raise OrientationError(f"iterations must be an integer in [0, 10], got {self.iterations!r}")
        if not 50.0 <= float(self.confidence_percentile) <= 100.0:
            raise OrientationError(f"confidence_percentile must be in [50, 100], got {self.confidence_percentile!r}")

    @property
    def margin(self) -> int:
        """Context around the mask's bounding box (px) that keeps every pass exact inside the mask.

        The bank reads ``radius`` px beyond the mask; the refinement, where only mask pixels vote, reads
        one Gaussian radius of (zero) weights beyond it, which a reflected crop border must not reach.
        """
        return max(self.radius, _gauss_radius(self.refine_sigma) if self.iterations else 0)


def _gauss_radius(sigma: float) -> int:
    """Radius of the kernel ``cv2.GaussianBlur`` uses for a float32 image at ``sigma`` (ksize 0)."""
    return round(sigma * 4) + 1


@dataclass(frozen=True)
class OrientationMap:
    """One view's orientation map, image-sized.

    Attributes:
        angle: ``(H, W)`` float32 strand direction θ ∈ [0, π) rad, from +u (right) toward +v (down); 0 where
            ``confidence`` is 0.
        confidence: ``(H, W)`` float32 in [0, 1]: peakedness of the filter response relative to this view's
            ``confidence_percentile`` percentile (see the module docstring); 0 outside the mask.
    """

    angle: np.ndarray
    confidence: np.ndarray

    def __post_init__(self) -> None:
        a, c = self.angle, self.confidence
        if not (isinstance(a, np.ndarray) and isinstance(c, np.ndarray)):
            raise OrientationError("angle and confidence must be numpy arrays")
        if a.ndim != 2 or a.shape != c.shape:
            raise OrientationError(f"angle {a.shape} and confidence {c.shape} must be equal (H, W) arrays")
        if a.dtype != np.float32 or c.dtype != np.float32:
            raise OrientationError(f"angle and confidence must be float32, got {a.dtype} and {c.dtype}")

    @property
    def shape(self) -> tuple[int, int]:
        return self.angle.shape

    @property
    def valid(self) -> np.ndarray:
        """``(H, W)`` bool: pixels with an orientation (confidence > 0)."""
        return self.confidence > 0


# ---------------------------------------------------------------------------------------------- filters
def filter_bank(config: OrientConfig = OrientConfig()) -> np.ndarray:
    """``(n, 2r+1, 2r+1)`` float32 zero-mean even Gabor kernels; kernel ``i`` detects strands at ``θ = i π / n``.

    Kernel coordinates are (column offset x → +u, row offset y → +v), so ``θ`` follows the map convention.
    Each kernel has unit L1 norm of its positive part, so responses of the bins are comparable.
    """
    return gabor_kernels(
        config.n_orientations,
        sigma_across=config.sigma_across,
        sigma_along=config.sigma_along,
        wavelength=config.wavelength,
        radius=config.radius,
    )


def gabor_kernels(n: int, *, sigma_across: float, sigma_along: float, wavelength: float, radius: int) -> np.ndarray:
    """:func:`filter_bank` for any ``n >= 1`` orientations (segmentation's texture cue uses a coarse bank)."""
    r = int(radius)
    if n < 1 or r < 1:
        raise OrientationError(f"a filter bank needs n >= 1 orientations and radius >= 1 px, got n={n}, radius={r}")
    y, x = np.mgrid[-r : r + 1, -r : r + 1].astype(np.float64)
    out = np.empty((n, 2 * r + 1, 2 * r + 1), np.float32)
    for i in range(n):
        th = i * math.pi / n
        s = x * math.cos(th) + y * math.sin(th)  # along the strand
        d = -x * math.sin(th) + y * math.cos(th)  # across it
        env = np.exp(-0.5 * (s / sigma_along) ** 2 - 0.5 * (d / sigma_across) ** 2)
        k = env * np.cos(2 * math.pi * d / wavelength)
        k -= env * (k.sum() / env.sum())  # zero mean, shaped like the envelope
        out[i] = k / k[k > 0].sum()
    return out


def bank_response(src: np.ndarray, kernels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One filter-bank pass on ``src`` ``(h, w)`` float32: ``(angle, raw confidence)``, both ``(h, w)`` float32.

    ``angle`` is the sub-bin argmax (rad in [0, π)), the raw confidence the Paris peakedness (units of the
    kernels' response to ``src``, i.e. of ``src``'s intensity).
    """
    src = np.ascontiguousarray(src, dtype=np.float32)
    if src.ndim != 2 or kernels.ndim != 3:
        raise OrientationError(f"bank_response needs a 2D image and (n, k, k) kernels, got {src.shape} and {kernels.shape}")
    return _one_pass(src, kernels)


@nb.njit(cache=True, nogil=True)
def _bank_stats(stack, step, angle, conf):  # pragma: no cover - compiled
    """Per pixel of ``|responses|`` ``(n, h, w)``: sub-bin argmax angle and Paris confidence, in place."""
    n, h, w = stack.shape
    dist = np.empty(n, np.float32)
    for k in range(n):
        kk = min(k, n - k)
        dist[k] = kk * step
    for y in range(h):
        for x in range(w):
            best = 0
            fm = stack[0, y, x]
            for k in range(1, n):
                v = stack[k, y, x]
                if v > fm:
                    fm = v
                    best = k
            if fm <= 0.0:
                angle[y, x] = 0.0
                conf[y, x] = 0.0
                continue
            a = stack[(best - 1) % n, y, x]
            c = stack[(best + 1) % n, y, x]
            den = a - 2.0 * fm + c
            off = 0.0
            if den < 0.0:
                off = 0.5 * (a - c) / den
                if off > 0.5:
                    off = 0.5
                elif off < -0.5:
                    off = -0.5
            t = (best + off) * step
            pi = np.float32(math.pi)
            if t < 0.0:
                t += pi
            elif t >= pi:
                t -= pi
            angle[y, x] = t
            acc = 0.0
            for k in range(n):
                dv = stack[k, y, x] - fm
                acc += dist[(k - best) % n] * dv * dv
            conf[y, x] = math.sqrt(acc)


def _one_pass(src: np.ndarray, kernels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Filter ``src`` (h, w) float32 with every kernel; return (angle, raw confidence), both (h, w) float32."""
    n = kernels.shape[0]
    stack = np.empty((n, *src.shape), np.float32)
    for i in range(n):
        cv2.filter2D(src, cv2.CV_32F, kernels[i], dst=stack[i], borderType=cv2.BORDER_REFLECT)
    np.abs(stack, out=stack)
    angle = np.empty(src.shape, np.float32)
    conf = np.empty(src.shape, np.float32)
    _bank_stats(stack, np.float32(math.pi / n), angle, conf)
    return angle, conf


def _refine(
    angle: np.ndarray, weight: np.ndarray, mask: np.ndarray, sigma: float, iterations: int
) -> tuple[np.ndarray, np.ndarray]:
    """Re-filter the weighted doubled-angle field ``iterations`` times (see the module docstring); float32 (h, w).

    Only ``mask`` pixels vote, in every pass, so nothing outside the mask (nor a crop border beyond one
    Gaussian radius from it) affects the result.
    """
    a, w = angle, weight
    outside = ~mask
    for _ in range(iterations):
        w[outside] = 0.0
        two = 2.0 * a
        vx = cv2.GaussianBlur(w * np.cos(two), (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
        vy = cv2.GaussianBlur(w * np.sin(two), (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
        norm = cv2.GaussianBlur(w, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
        mag = np.hypot(vx, vy)
        a = np.arctan2(vy, vx) * np.float32(0.5)
        a[a < 0] += np.float32(np.pi)
        w = np.where(norm > 1e-12, mag * mag / np.maximum(norm, 1e-12), np.float32(0.0)).astype(np.float32)
    return a.astype(np.float32, copy=False), w


def _grey(image: np.ndarray) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3)):
        raise OrientationError(f"image must be an (H, W, 3) BGR or (H, W) grey array, got {getattr(image, 'shape', type(image))}")
    if image.dtype == np.uint8:
        g = image if image.ndim == 2 else (image[..., 0] if image.shape[2] == 1 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
        return g.astype(np.float32) * np.float32(1.0 / 255.0)
    if image.dtype in (np.float32, np.float64):
        f = image.astype(np.float32, copy=False)
        return f if f.ndim == 2 else (f[..., 0] if f.shape[2] == 1 else cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    raise OrientationError(f"image must be uint8 or float, got {image.dtype}")


def _bbox(mask: np.ndarray, margin: int) -> tuple[int, int, int, int] | None:
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    h, w = mask.shape
    return (
        max(0, int(rows[0]) - margin),
        min(h, int(rows[-1]) + 1 + margin),
        max(0, int(cols[0]) - margin),
        min(w, int(cols[-1]) + 1 + margin),
    )


@functools.lru_cache(maxsize=8)
def _cached_bank(config: OrientConfig) -> np.ndarray:
    bank = filter_bank(config)
    bank.setflags(write=False)
    return bank


def orientation_map(
    image: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    config: OrientConfig = OrientConfig(),
) -> OrientationMap:
    """Orientation and confidence of every hair pixel of one photo.

    Args:
        image: ``(H, W, 3)`` uint8 BGR (or ``(H, W)`` grey, uint8 or float in [0, 1]).
        mask: ``(H, W)`` bool hair mask; work is restricted to its bounding box (plus ``config.margin``) and
            the maps are 0 outside it. None: the whole image counts as hair.
        config: filter bank and refinement parameters.

    Returns an :class:`OrientationMap` of the image's size (see the module docstring for the convention).
    """
    grey = _grey(image)
    h, w = grey.shape
    if mask is None:
        mask = np.ones((h, w), bool)
    mask = np.asarray(mask)
    if mask.shape != (h, w):
        raise OrientationError(f"mask shape {mask.shape} differs from the image's {(h, w)}")
    mask = mask.astype(bool, copy=False)
    angle = np.zeros((h, w), np.float32)
    conf = np.zeros((h, w), np.float32)
    box = _bbox(mask, config.margin)
    if box is None:
        return OrientationMap(angle, conf)
    y0, y1, x0, x1 = box
    src = np.ascontiguousarray(grey[y0:y1, x0:x1])
    m = mask[y0:y1, x0:x1]
    a, c = _one_pass(src, _cached_bank(config))
    a, c = _refine(a, c, m, config.refine_sigma, config.iterations)
    inside = c[m]
    scale = float(np.percentile(inside, config.confidence_percentile)) if inside.size else 0.0
    if scale > 0:
        c *= np.float32(1.0 / scale)
        np.minimum(c, 1.0, out=c)
    else:
        c[:] = 0.0
    c[~m] = 0.0
    a[(c <= 0) | (a >= np.float32(math.pi))] = 0.0  # θ = π (float rounding) is θ = 0
    angle[y0:y1, x0:x1] = a
    conf[y0:y1, x0:x1] = c
    return OrientationMap(angle, conf)


def orientation_maps(
    images: Iterable[np.ndarray],
    masks: Iterable[np.ndarray | None] | None = None,
    *,
    config: OrientConfig = OrientConfig(),
    workers: int = 2,
) -> list[OrientationMap]:
    """:func:`orientation_map` of many views on ``workers`` threads (cv2 and the numba kernel release the GIL).

    ``masks`` (one per image, None entries allowed) default to None. While it runs with ``workers > 1``, cv2's
    process-wide thread count is set to 1 (restored afterwards), so each view's filtering stays on its thread.
    """
    imgs: Sequence[np.ndarray] = list(images)
    ms: list[np.ndarray | None] = [None] * len(imgs) if masks is None else list(masks)
    if len(ms) != len(imgs):
        raise OrientationError(f"got {len(imgs)} images but {len(ms)} masks")
    if workers < 1:
        raise OrientationError(f"workers must be >= 1, got {workers}")
    t0 = time.perf_counter()
    out = map_threads(lambda im_m: orientation_map(im_m[0], mask=im_m[1], config=config), zip(imgs, ms, strict=True),
                      workers=workers)
    log.info("orientation maps of %d views in %.2f s (%d threads)", len(out), time.perf_counter() - t0, workers)
    return out


def angular_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sign-free difference of orientations (rad, any real, taken mod π): values in [0, π/2], float32 or wider."""
    a = np.asarray(a)
    b = np.asarray(b)
    dt = np.result_type(a.dtype, b.dtype, np.float32)
    d = np.mod(a.astype(dt) - b.astype(dt), dt.type(np.pi))
    return np.minimum(d, dt.type(np.pi) - d)


# ---------------------------------------------------------------------------------------------- files
def confidence_path(path: str | Path) -> Path:
    """Where :func:`save_orientation_map` puts the confidence of the angle PNG ``path``: ``<stem>.conf.png``."""
    p = Path(path)
    return p.with_name(p.stem + ".conf.png")


def save_orientation_map(path: str | Path, omap: OrientationMap) -> tuple[Path, Path]:
    """Write the angle PNG at ``path`` (must end in ``.png``) and the confidence PNG beside it; returns both paths."""
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise OrientationError(f"orientation map path {p} must end in .png")
    valid = omap.confidence > 0
    c = np.clip(np.rint(omap.confidence.astype(np.float64) * 65535.0), 0, 65535).astype(np.uint16)
    c[valid & (c == 0)] = 1
    cp = confidence_path(p)
    for target, data in ((p, encode_orientation(omap.angle, valid)), (cp, c)):
        if not cv2.imwrite(str(target), data):
            raise OrientationError(f"cannot write {target}")
    return p, cp


def _read16(path: Path) -> np.ndarray:
    if not path.is_file():
        raise OrientationFileMissing(2, "orientation map file is missing", str(path))
    img = imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise OrientationError(f"{path} is not a readable PNG")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise OrientationError(f"{path} must be a one-channel 16-bit PNG, got shape {img.shape} {img.dtype}")
    return img


def load_orientation_map(path: str | Path) -> OrientationMap:
    """Read what :func:`save_orientation_map` wrote at ``path`` (angle PNG) and ``<stem>.conf.png``."""
    p = Path(path)
    av = _read16(p)
    cv_ = _read16(confidence_path(p))
    if av.shape != cv_.shape:
        raise OrientationError(f"{p} is {av.shape[1]}x{av.shape[0]} but its confidence is {cv_.shape[1]}x{cv_.shape[0]}")
    angle, valid = decode_orientation(av)
    conf = cv_.astype(np.float32) * np.float32(1.0 / 65535.0)
    if np.any(valid != (cv_ > 0)):
        raise OrientationError(f"{p}: pixels with an angle and pixels with confidence > 0 differ")
    return OrientationMap(angle, conf)


def orientation_preview(omap: OrientationMap, image: np.ndarray | None = None) -> np.ndarray:
    """``(H, W, 3)`` uint8 BGR picture: hue = angle (red 0, through green, to blue near π), value = confidence.

    With ``image`` (``(H, W, 3)`` uint8 BGR), pixels are blended over the dimmed grey photo by confidence, so
    the hair's context stays visible.
    """
    h, w = omap.shape
    hsv = np.empty((h, w, 3), np.uint8)
    hsv[..., 0] = np.clip(omap.angle * (180.0 / np.pi), 0, 179).astype(np.uint8)
    hsv[..., 1] = 255
    hsv[..., 2] = np.clip(omap.confidence * 255.0 + 0.5, 0, 255).astype(np.uint8)
    bgr = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    if image is None:
        return bgr
    if image.shape[:2] != (h, w):
        raise OrientationError(f"preview image shape {image.shape[:2]} differs from the map's {(h, w)}")
    grey = _grey(image)
    base = np.repeat((grey * 0.5 * 255.0)[..., None], 3, axis=2)
    alpha = np.clip(omap.confidence * 2.0, 0.0, 1.0)[..., None]
    hsv[..., 2] = 255
    full = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR).astype(np.float32)
    return np.clip(base * (1 - alpha) + full * alpha + 0.5, 0, 255).astype(np.uint8)
