"""Fusion of per-view hair depth maps into one point cloud, keeping only multi-view-consistent depths.

Each pixel with a depth is a 3D point ``X``. It is checked against the depth maps of up to
``max_candidates`` other views (those whose directions from the scene centre are nearest the pixel's own view,
within ``max_angle_deg``): view ``s`` **agrees** when its depth at ``X``'s projection, back-projected and
projected into the reference, lands within ``max_reprojection_px`` of the pixel with a depth within
``max_depth_diff`` (relative) of the pixel's — the forward-backward check of COLMAP's fusion and of
Gipuma. View ``s`` is **violated** when ``X`` lies clearly in front of the surface ``s`` saw there (``X``
would have hidden it). A pixel is kept when at least ``min_views`` views (itself included) agree and the
violations do not outnumber the agreeing views; its point is the mean of ``X`` and the agreeing views'
back-projections, which averages the views' depth noise.

**Silhouettes** (the recon's own floaters, issue 18): depth pixels at the edge of their view's hair mask,
where the matching window straddles hair and background, give points that land off the hair in some view
that sees them two to six times as often as the others (a quarter to a half of them, against 8 % inside;
wavy, textured booth, automatic masks). Two tests there, on each depth map's own view:

* pixels within ``silhouette_erode_px`` of the edge of the view's hair mask (pixels of the depth map, the mask
  resampled to it as the stereo does) are dropped;
* pixels within ``silhouette_band_px`` of it must land on the hair masks of the views that see them: of the
  ``mask_views`` candidates nearest in direction, those that see ``X`` **off their mask** (``X`` projects into
  the view, is not hidden behind the surface its depth map holds there (more than ``3 max_depth_diff``
  behind; a pixel without depth hides nothing) and lands on a non-hair pixel of its mask, full image
  resolution) may number at most ``max_off_mask_ratio`` times the agreeing views.

The test is kept to the band because away from the edge a neighbour's mask misses hair (segmentation) or
reads off the hair where the face or the shoulders hide it, more often than stereo leaves floaters there:
judging every pixel cost 0.01–0.05 of coverage on the synthetic shoots, the band 0.002–0.004
(``benchmarks/bench_mvs.py``; ``benchmarks/RESULTS.md``).

The kept points of every view are merged on a ``voxel`` grid (mm): one point per occupied cell, the
support-weighted mean of its points; the cell's support is the sum of its points' agreeing views + 1. That
removes the duplicates that every surface point seen by many views would otherwise leave.

Depth maps are :class:`recon.mvs.DepthMap` (any object with ``name``, ``depth (h, w)``, ``camera`` (pinhole at
the depth map's resolution) and ``image`` (pose)); units are mm, world frame. The views
(:class:`recon.mvs.StereoView`, full image resolution) must be the pinhole views the depth maps were made
from (:func:`recon.mvs.undistort_view`, as :func:`recon.mvs.hair_cloud` does); a distorted one raises
:class:`FusionError`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from recon import _mvs_kernels as kern
from recon.errors import ReconError

if TYPE_CHECKING:  # the dataclasses live in recon.mvs, which imports this module
    from recon.mvs import DepthMap, StereoView

__all__ = ["FusionConfig", "FusionError", "fuse_depth_maps", "merge_voxels"]

log = logging.getLogger(__name__)


class FusionError(ReconError, ValueError):
    """Fusion got inconsistent inputs (depth maps that do not match the views) or a bad configuration."""


@dataclass(frozen=True)
class FusionConfig:
    """Depth-map fusion parameters.

    Attributes:
        min_views: views (the depth map's own included) that must agree on a point for it to be kept.
        max_reprojection_px: forward-backward reprojection tolerance, pixels of the depth maps.
        max_depth_diff: relative depth tolerance of the forward-backward check (0.004 at 1.2 m is ~5 mm).
        max_candidates: other views each depth map is checked against (nearest directions first).
        max_angle_deg: candidates must look from within this angle (at the scene centre) of the view.
        voxel: merging cell size, mm.
        silhouette_erode_px: depth pixels this close to the edge of their view's hair mask (pixels of the depth
            map, Euclidean distance to the nearest non-hair pixel) are dropped; 0 keeps them.
        silhouette_band_px: depth pixels this close to the edge (same units) get the hair-mask test; 0: none.
        mask_views: the nearest candidates that judge the band's pixels by their hair masks.
        max_off_mask_ratio: a band pixel is kept when the views that see its point off their masks number at
            most this many per agreeing view (the reference not counted): 0.5 allows none for one agreeing
            view, one for two or three, ...; 0 allows none.
    """

    min_views: int = 3
    max_reprojection_px: float = 1.0
    max_depth_diff: float = 0.004
    max_candidates: int = 12
    max_angle_deg: float = 70.0
    voxel: float = 1.0
    silhouette_erode_px: float = 1.0
    silhouette_band_px: float = 2.0
    mask_views: int = 8
    max_off_mask_ratio: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.min_views, int) or isinstance(self.min_views, bool) or not 1 <= self.min_views <= 64:
            raise FusionError(f"FusionConfig: min_views must be an integer in [1, 64], got {self.min_views!r}")
        if not isinstance(self.max_candidates, int) or not 1 <= self.max_candidates <= 256:
            raise FusionError(f"FusionConfig: max_candidates must be an integer in [1, 256], got {self.max_candidates!r}")
        for name in ("max_reprojection_px", "max_depth_diff", "voxel"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise FusionError(f"FusionConfig: {name} must be a finite number > 0, got {v!r}")
        if not 0.0 < self.max_angle_deg <= 180.0:
            raise FusionError(f"FusionConfig: max_angle_deg must be in (0, 180], got {self.max_angle_deg!r}")
        for name in ("silhouette_erode_px", "silhouette_band_px", "max_off_mask_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
                raise FusionError(f"FusionConfig: {name} must be a finite number >= 0, got {v!r}")
        if not isinstance(self.mask_views, int) or isinstance(self.mask_views, bool) or not 0 <= self.mask_views <= 256:
            raise FusionError(f"FusionConfig: mask_views must be an integer in [0, 256], got {self.mask_views!r}")


def _candidates(images: Sequence, config: FusionConfig) -> list[np.ndarray]:
    """Per view, the other views to check against: nearest directions from the rig's meeting point first."""
    centres = np.array([im.centre for im in images])
    axes = np.array([im.rotation[2] for im in images])
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for c, ax in zip(centres, axes, strict=True):
        p = np.eye(3) - np.outer(ax, ax)
        a += p
        b += p @ c
    centre = np.linalg.lstsq(a, b, rcond=None)[0]
    d = centres - centre
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    ang = np.degrees(np.arccos(np.clip(d @ d.T, -1.0, 1.0)))
    out = []
    for i in range(len(images)):
        order = np.argsort(ang[i], kind="stable")
        order = order[(order != i) & (ang[i, order] <= config.max_angle_deg)]
        out.append(order[: config.max_candidates].astype(np.int64))
    return out


def merge_voxels(points: np.ndarray, support: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge ``(N, 3)`` points on a ``voxel`` (mm) grid: support-weighted mean per cell, supports summed.

    Returns ``(points (M, 3) float32, support (M,) int32)``, cells in lexicographic order of their indices.
    """
    if len(points) == 0:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.int32)
    p = np.asarray(points, np.float64)
    cell = np.floor(p / voxel).astype(np.int64)
    cell -= cell.min(axis=0)
    dims = cell.max(axis=0) + 1
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    uniq, inverse = np.unique(key, return_inverse=True)
    w = np.asarray(support, np.float64)
    wsum = np.bincount(inverse, weights=w, minlength=len(uniq))
    out = np.stack([np.bincount(inverse, weights=w * p[:, k], minlength=len(uniq)) for k in range(3)], axis=1) / wsum[:, None]
    return out.astype(np.float32), np.rint(wsum).astype(np.int32)


def fuse_depth_maps(
    views: Sequence[StereoView],
    depths: Mapping[str, DepthMap],
    *,
    config: FusionConfig = FusionConfig(),
) -> tuple[np.ndarray, np.ndarray]:
    """Fuse the views' depth maps into ``(points (N, 3) float32 mm world, support (N,) int32)``.

    ``support`` counts the depth-map pixels' agreeing views (+ 1 each) merged into a point: a point kept from
    ``k`` views of ``min_views`` agreeing ones has support ≥ ``min_views``. The views' hair masks
    (``views[i].mask``) drive the silhouette tests (module docstring; ``silhouette_erode_px=0`` and
    ``silhouette_band_px=0`` turn them off). Views without a depth map are ignored (their masks judge
    nothing); a depth map whose name is not a view raises :class:`FusionError`.
    """
    t0 = time.perf_counter()
    names = [v.name for v in views]
    extra = sorted(set(depths) - set(names))
    if extra:
        raise FusionError(f"depth maps {extra[:3]} belong to no view")
    maps = [depths[n] for n in names if n in depths]
    if not maps:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.int32)
    hmax = max(m.depth.shape[0] for m in maps)
    wmax = max(m.depth.shape[1] for m in maps)
    stack = np.zeros((len(maps), hmax, wmax), np.float32)
    sizes = np.zeros((len(maps), 2), np.int64)
    ks = np.zeros((len(maps), 4))
    rs = np.zeros((len(maps), 3, 3))
    ts = np.zeros((len(maps), 3))
    for i, m in enumerate(maps):
        h, w = m.depth.shape
        stack[i, :h, :w] = m.depth
        sizes[i] = (h, w)
        fx, fy = m.camera.focal
        cx, cy = m.camera.principal_point
        ks[i] = (fx, fy, cx, cy)
        rs[i] = m.image.rotation
        ts[i] = m.image.tvec
    cands = _candidates([m.image for m in maps], config) if len(maps) > 1 else [np.zeros(0, np.int64)]
    by_name = {v.name: v for v in views}
    mask_views = min(config.mask_views, config.max_candidates) if config.silhouette_band_px > 0 else 0
    masks, mask_scale = _mask_stack([by_name[m.name] for m in maps], maps, mask_views > 0)
    all_pts = []
    all_sup = []
    n_edge = n_off = 0
    for i, m in enumerate(maps):
        h, w = m.depth.shape
        pts = np.zeros((h, w, 3))
        sup = np.zeros((h, w), np.int32)
        viol = np.zeros((h, w), np.int32)
        off = np.zeros((h, w), np.int32)
        kern.consistency_kernel(
            i, stack, sizes, ks, rs, ts, cands[i], float(config.max_reprojection_px), float(config.max_depth_diff),
            masks, mask_scale, mask_views, pts, sup, viol, off,
        )  # fmt: skip
        keep = (sup + 1 >= config.min_views) & (viol <= sup)
        if config.silhouette_erode_px > 0 or mask_views > 0:
            edge = _edge_distance(by_name[m.name], (w, h))
            drop = keep & (edge <= config.silhouette_erode_px + 1e-6)
            n_edge += int(np.count_nonzero(drop))
            keep &= ~drop
            if mask_views > 0:
                drop = keep & (edge <= config.silhouette_band_px + 1e-6) & (off > config.max_off_mask_ratio * sup + 1e-9)
                n_off += int(np.count_nonzero(drop))
                keep &= ~drop
        all_pts.append(pts[keep])
        all_sup.append(sup[keep] + 1)
    points = np.concatenate(all_pts)
    support = np.concatenate(all_sup)
    n_raw = len(points)
    points, support = merge_voxels(points, support, config.voxel)
    log.info("fusion: %d views, %d consistent pixels (%d more at the masks' edges, %d more off the masks near them) "
             "merged into %d points in %.1f s", len(maps), n_raw, n_edge, n_off, len(points), time.perf_counter() - t0)
    return points, support


def _pinhole_mask(view: StereoView) -> np.ndarray:
    """The view's hair mask, which must be in its pinhole (undistorted) image, as the depth maps are."""
    if view.camera.has_distortion:
        raise FusionError(f"view {view.name} has lens distortion: fusion needs the undistorted views the depth maps "
                          "were made from (recon.mvs.undistort_view)")
    return view.mask


def _edge_distance(view: StereoView, size: tuple[int, int]) -> np.ndarray:
    """``(h, w)`` float32 distance (depth-map pixels) from each hair pixel to the nearest non-hair pixel, 0 off the hair.

    The mask is resampled to the depth map's ``size`` ``(w, h)`` as the stereo does (area average >= 0.5).
    """
    import cv2

    mask: np.ndarray = _pinhole_mask(view).astype(np.float32)
    if (mask.shape[1], mask.shape[0]) != size:
        mask = np.asarray(cv2.resize(mask, size, interpolation=cv2.INTER_AREA))
    hair = (mask >= 0.5).astype(np.uint8)
    return np.asarray(cv2.distanceTransform(hair, cv2.DIST_L2, cv2.DIST_MASK_PRECISE), np.float32)


def _mask_stack(views: Sequence[StereoView], maps: Sequence[DepthMap], use: bool) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's hair masks: ``(masks (V, H, W) uint8 zero-padded, scale (V, 2) float64)``.

    Each view's pinhole mask at full resolution; ``scale`` is mask pixels per depth-map pixel along ``u`` and
    ``v``. Without ``use``, a ``(V, 1, 1)`` placeholder.
    """
    if not use:
        return np.zeros((len(maps), 1, 1), np.uint8), np.ones((len(maps), 2))
    out = [np.asarray(_pinhole_mask(v), np.uint8) for v in views]
    hmax = max(m.shape[0] for m in out)
    wmax = max(m.shape[1] for m in out)
    stack = np.zeros((len(out), hmax, wmax), np.uint8)
    scale = np.ones((len(out), 2))
    for i, (mask, dm) in enumerate(zip(out, maps, strict=True)):
        stack[i, : mask.shape[0], : mask.shape[1]] = mask
        scale[i] = (mask.shape[1] / dm.depth.shape[1], mask.shape[0] / dm.depth.shape[0])
    return stack, scale
