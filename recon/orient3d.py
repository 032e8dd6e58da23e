"""3D hair orientation of cloud points from the views' 2D orientation maps (Wei et al. 2005; Luo et al. 2013).

A view that sees point ``X`` and measures the 2D strand angle ``θ`` there constrains the 3D line direction
``d`` to the plane through its camera centre that contains the viewing ray and the image direction
``(cos θ, sin θ)``: every direction in that plane projects to ``θ`` at ``X``. With plane normals ``n_v``
(unit, world frame) and weights ``w_v`` (the 2D orientation confidence), the direction that best satisfies
all views — maximises the projected orientation consistency — is the least-squares intersection of the
planes::

    d = argmin_{|d| = 1} Σ_v w_v (n_v · d)²  =  the eigenvector of the smallest eigenvalue of  M = Σ_v w_v n_v n_vᵀ

Robustness: a view whose angle is wrong (occlusion missed by the depth test, a stray strand, a bad 2D
estimate) has a large residual ``r_v = |n_v · d|`` (the sine of the angle between ``d`` and its plane); the
solve is iterated with Geman–McClure weights ``w_v / (1 + (r_v / sin σ)²)²`` (iteratively reweighted least
squares). Their influence falls off with the residual, so a gross outlier ends with almost no weight (Cauchy
weights, which fall off only as ``1 / r²``, left ~0.5° of bias from one bad view among six in our tests).

Confidence in [0, 1], from the eigenvalues ``λ0 ≤ λ1 ≤ λ2`` of the final ``M`` (weights ``W = Σ w_v``):
``(1 - λ0 / λ1)`` — how much better ``d`` fits than the next-best direction, 0 for no agreement — times
``min(1, (λ1 / W) / sin²(min_spread / 2))`` — whether the planes are spread enough to pin ``d`` down
(two planes at angle α give ``λ1 / W = sin²(α / 2)``; views whose planes nearly coincide leave ``d`` free
within them). Points seen by fewer than ``min_views`` views get confidence 0.

Visibility: a view sees a point when it projects into the view and, where the view has a depth map, the
point lies at most ``depth_tolerance`` mm behind the map's surface there (occluded views are skipped; the
test is one-sided because single-view hair depths are noisy and the fused point is the better estimate). The maps
are used at ``scale`` of the image size as doubled-angle fields (confidence-weighted, area-averaged).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hairfit.progress import Progress, no_progress, steps
from recon import _mvs_kernels as kern
from recon.errors import ReconError

if TYPE_CHECKING:  # the dataclasses live in recon.mvs, which imports this module
    from recon.mvs import DepthMap, StereoView

__all__ = ["Orient3DConfig", "Orient3DError", "orient_points", "solve_line_directions"]

log = logging.getLogger(__name__)


class Orient3DError(ReconError, ValueError):
    """Bad input to the 3D orientation solve (shapes, configuration)."""


@dataclass(frozen=True)
class Orient3DConfig:
    """Parameters of the 3D orientation solve.

    Attributes:
        scale: resolution of the orientation fields used (fraction of the image size).
        max_views: planes used per point (the first seeing views in view order).
        min_views: points seen by fewer views get confidence 0.
        depth_tolerance: a view sees a point at most this far behind its depth map's surface, mm.
        irls_iterations: reweighting rounds after the first solve (0: plain least squares).
        residual_deg: Geman–McClure scale σ of the plane residuals, degrees.
        min_spread_deg: plane spread that gives full conditioning confidence, degrees.
        min_confidence: :func:`recon.mvs.hair_cloud` drops points below this confidence.
        chunk: points per vectorised block (bounds the memory: chunk · max_views · 32 bytes).
    """

    scale: float = 1.0
    max_views: int = 32
    min_views: int = 2
    depth_tolerance: float = 4.0
    irls_iterations: int = 3
    residual_deg: float = 10.0
    min_spread_deg: float = 25.0
    min_confidence: float = 0.05
    chunk: int = 200_000

    def __post_init__(self) -> None:
        def fail(msg: str) -> None:
            raise Orient3DError(f"Orient3DConfig: {msg}")

        if not 0.05 <= self.scale <= 1.0:
            fail(f"scale must be in [0.05, 1], got {self.scale!r}")
        for name, lo, hi in (("max_views", 2, 256), ("min_views", 1, 256), ("irls_iterations", 0, 20), ("chunk", 1, 10**8)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                fail(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        if self.min_views > self.max_views:
            fail(f"min_views ({self.min_views}) must not exceed max_views ({self.max_views})")
        for name in ("depth_tolerance", "residual_deg", "min_spread_deg"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                fail(f"{name} must be a finite number > 0, got {v!r}")
        if not 0.0 <= self.min_confidence <= 1.0:
            fail(f"min_confidence must be in [0, 1], got {self.min_confidence!r}")


def solve_line_directions(
    normals: np.ndarray,
    weights: np.ndarray,
    *,
    irls_iterations: int = 3,
    residual_deg: float = 10.0,
    min_spread_deg: float = 25.0,
    min_views: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares intersection of weighted planes through the origin, per point, with IRLS.

    Args:
        normals: ``(N, V, 3)`` plane normals (unit; rows with weight 0 are ignored).
        weights: ``(N, V)`` non-negative weights.
        irls_iterations, residual_deg, min_spread_deg, min_views: see :class:`Orient3DConfig`.

    Returns ``(directions (N, 3) float64 unit, confidence (N,) float64 in [0, 1])`` (module docstring).
    """
    n = np.asarray(normals, np.float64)
    w0 = np.asarray(weights, np.float64)
    if n.ndim != 3 or n.shape[2] != 3 or w0.shape != n.shape[:2]:
        raise Orient3DError(f"normals must be (N, V, 3) and weights (N, V), got {n.shape} and {w0.shape}")
    if (w0 < 0).any() or not np.isfinite(w0).all() or not np.isfinite(n).all():
        raise Orient3DError("weights must be finite and >= 0, normals finite")
    sig2 = math.sin(math.radians(residual_deg)) ** 2
    w = w0
    for it in range(irls_iterations + 1):
        m = np.einsum("nv,nvi,nvj->nij", w, n, n)
        vals, vecs = np.linalg.eigh(m)
        d = vecs[:, :, 0]
        if it == irls_iterations:
            break
        r2 = np.einsum("nvi,ni->nv", n, d) ** 2
        w = w0 / (1.0 + r2 / sig2) ** 2
    lam0, lam1 = np.maximum(vals[:, 0], 0.0), np.maximum(vals[:, 1], 0.0)
    wsum = w.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        fit = np.where(lam1 > 1e-12 * np.maximum(wsum, 1e-300), 1.0 - lam0 / lam1, 0.0)
        spread = np.where(wsum > 0, lam1 / wsum, 0.0) / math.sin(math.radians(min_spread_deg) / 2.0) ** 2
    conf = np.clip(fit, 0.0, 1.0) * np.clip(spread, 0.0, 1.0)
    conf[(w0 > 0).sum(axis=1) < min_views] = 0.0
    # line directions are sign-free: make the sign canonical (+y component non-negative)
    flip = d[:, 1] < 0
    d[flip] = -d[flip]
    return d, conf


def _fields(views: Sequence[StereoView], scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(fields (V, h, w, 2) float32, sizes (V, 2) int64, intrinsics (V, 4))`` at ``scale``."""
    import cv2

    cams = []
    for v in views:
        w = max(1, round(v.camera.width * scale))
        h = max(1, round(v.camera.height * scale))
        cams.append((v.camera, w, h))
    hmax = max(h for _, _, h in cams)
    wmax = max(w for _, w, _ in cams)
    fields = np.zeros((len(views), hmax, wmax, 2), np.float32)
    sizes = np.zeros((len(views), 2), np.int64)
    ks = np.zeros((len(views), 4))
    for i, (v, (cam, w, h)) in enumerate(zip(views, cams, strict=True)):
        c = np.clip(v.confidence, 0.0, 1.0) * v.mask
        a = (c * np.cos(2.0 * v.angle)).astype(np.float32)
        b = (c * np.sin(2.0 * v.angle)).astype(np.float32)
        if (w, h) != (cam.width, cam.height):
            a = cv2.resize(a, (w, h), interpolation=cv2.INTER_AREA)
            b = cv2.resize(b, (w, h), interpolation=cv2.INTER_AREA)
        fields[i, :h, :w, 0] = a
        fields[i, :h, :w, 1] = b
        sizes[i] = (h, w)
        sx, sy = w / cam.width, h / cam.height
        fx, fy = cam.focal
        cx, cy = cam.principal_point
        ks[i] = (fx * sx, fy * sy, cx * sx, cy * sy)
    return fields, sizes, ks


def orient_points(
    points: np.ndarray,
    views: Sequence[StereoView],
    *,
    config: Orient3DConfig = Orient3DConfig(),
    depths: Mapping[str, DepthMap] | None = None,
    progress: Progress = no_progress,
) -> tuple[np.ndarray, np.ndarray]:
    """3D line direction and confidence of every point from the views' 2D orientation maps.

    Args:
        points: ``(N, 3)`` world points, mm.
        views: the calibrated views (pinhole; see :func:`recon.mvs.undistort_view`) with angle and confidence maps.
        config: solve parameters.
        depths: depth maps by view name for the visibility test; None: a view sees every point projecting
            into it (only the robust reweighting then rejects occluded views).
        progress: ``progress("orientation", fraction)`` after each block of points.

    Returns ``(directions (N, 3) float32 unit, confidence (N,) float32 in [0, 1])``.
    """
    t0 = time.perf_counter()
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if not np.isfinite(p).all():
        raise Orient3DError("points hold NaN or infinite values")
    if not views:
        raise Orient3DError("orient_points needs at least one view")
    for v in views:
        if v.camera.has_distortion:
            raise Orient3DError(f"view {v.name} has lens distortion: undistort it first (recon.mvs.undistort_view)")
    fields, sizes, ks = _fields(views, config.scale)
    rs = np.array([v.image.rotation for v in views])
    ts = np.array([v.image.tvec for v in views])
    centres = np.array([v.centre for v in views])
    maps = [None if depths is None else depths.get(v.name) for v in views]
    dh = max([m.depth.shape[0] for m in maps if m is not None], default=1)
    dw = max([m.depth.shape[1] for m in maps if m is not None], default=1)
    dstack = np.zeros((len(views), dh, dw), np.float32)
    dsize = np.zeros((len(views), 2), np.int64)
    dscale = np.ones(len(views))
    for i, m in enumerate(maps):
        if m is None:
            continue
        h, w = m.depth.shape
        dstack[i, :h, :w] = m.depth
        dsize[i] = (h, w)
        dscale[i] = w / sizes[i, 1]
    directions = np.zeros((len(p), 3), np.float32)
    confidence = np.zeros(len(p), np.float32)
    for start in range(0, len(p), config.chunk):
        block = p[start : start + config.chunk]
        normals = np.zeros((len(block), config.max_views, 3))
        weights = np.zeros((len(block), config.max_views))
        kern.orientation_sums_kernel(
            np.ascontiguousarray(block), ks, rs, ts, centres, fields, sizes, dstack, dsize, dscale,
            float(config.depth_tolerance), int(config.max_views), normals, weights,
        )  # fmt: skip
        d, c = solve_line_directions(
            normals, weights, irls_iterations=config.irls_iterations, residual_deg=config.residual_deg,
            min_spread_deg=config.min_spread_deg, min_views=config.min_views,
        )  # fmt: skip
        directions[start : start + len(block)] = d
        confidence[start : start + len(block)] = c
        steps(progress, "orientation", min(start + config.chunk, len(p)), len(p))
    log.info("3D orientation of %d points from %d views in %.1f s (median confidence %.2f)", len(p), len(views),
             time.perf_counter() - t0, float(np.median(confidence)) if len(p) else 0.0)
    return directions, confidence
